#version 430
// Overlays: colour from overlay.vert, linear with FLOAT_TARGETS, else sRGB-encoded as in
// mesh.frag. The renderer draws them into the colour target alone: the depth and normal
// targets describe the face.
#include "common.glsl"

centroid in vec3 v_color;

layout(location = 0) out vec4 out_color;

void main() {
#ifdef FLOAT_TARGETS
    out_color = vec4(v_color, 1.0);
#else
    out_color = vec4(linear_to_srgb(v_color), 1.0);
#endif
}
