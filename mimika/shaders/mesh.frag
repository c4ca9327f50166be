#version 430
#include "common.glsl"

uniform sampler2D u_texture;
uniform int u_mode;          // 0 clay, 1 texture, 2 vertex colour (weight map)
uniform vec3 u_clay;         // linear albedo
uniform bool u_encode_srgb;  // 8-bit target: write sRGB; float target: write linear

in vec3 v_pos_view;
in vec3 v_normal_view;
in vec3 v_normal_world;
in vec2 v_uv;
in vec3 v_color;

layout(location = 0) out vec4 out_color;
layout(location = 1) out vec4 out_depth;   // (distance along the view axis, 1): coverage in .y
layout(location = 2) out vec4 out_normal;  // (world normal, 1)

void main() {
    vec3 albedo = u_clay;
    if (u_mode == 1) albedo = srgb_to_linear(texture(u_texture, v_uv).rgb);
    else if (u_mode == 2) albedo = v_color;
    vec3 c = shade(albedo, v_normal_view, v_pos_view);
    out_color = vec4(u_encode_srgb ? linear_to_srgb(c) : c, 1.0);
    out_depth = vec4(-v_pos_view.z, 1.0, 0.0, 0.0);
    vec3 n = normalize(v_normal_world);
    if (dot(v_normal_view, -v_pos_view) < 0.0) n = -n;
    out_normal = vec4(n, 1.0);
}
