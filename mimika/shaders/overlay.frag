#version 430
#include "common.glsl"

uniform bool u_encode_srgb;
uniform bool u_lit;

in vec3 v_color;
in vec3 v_normal_view;
in vec3 v_pos_view;

layout(location = 0) out vec4 out_color;
layout(location = 1) out vec4 out_depth;
layout(location = 2) out vec4 out_normal;

void main() {
    vec3 c = u_lit ? shade(v_color, v_normal_view, v_pos_view) : v_color;
    out_color = vec4(u_encode_srgb ? linear_to_srgb(c) : c, 1.0);
    out_depth = vec4(-v_pos_view.z, 1.0, 0.0, 0.0);
    out_normal = vec4(0.0);
}
