#version 430
// Transform-feedback pass: Eq. 8 per rig vertex, written to the positions buffer.
#include "skin.glsl"

in vec3 in_p0;
in ivec3 in_i0;
in ivec3 in_i1;
in vec3 in_w0;
in vec3 in_w1;
out vec3 out_pos;

void main() {
    out_pos = skin(in_p0, in_i0, in_i1, in_w0, in_w1);
}
