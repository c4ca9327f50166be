#version 430
// The surface. Compile-time options (prepended by the renderer after #version):
//   ALBEDO_TEXTURE  albedo from u_texture (an SRGB8_ALPHA8 texture: the sampler returns linear
//                   colour); otherwise the per-vertex colour (clay or weight map), linear.
//   FLOAT_TARGETS   three float targets: linear colour, (view depth, coverage), world normal;
//                   otherwise one 8-bit target that gets sRGB-encoded colour, per MSAA sample
//                   (resolve.frag then averages the samples in linear light).
#include "common.glsl"

uniform sampler2D u_texture;

centroid in vec2 v_uv;
centroid in vec3 v_color;
centroid in vec3 v_diffuse;
centroid in vec3 v_specular;
#ifdef FLOAT_TARGETS
centroid in vec3 v_pos_view;
centroid in vec3 v_normal_view;
centroid in vec3 v_normal_world;
#endif

layout(location = 0) out vec4 out_color;
#ifdef FLOAT_TARGETS
layout(location = 1) out vec4 out_depth;   // (distance along the view axis, 1): coverage in .y
layout(location = 2) out vec4 out_normal;  // (world normal facing the camera, 1)
#endif

void main() {
#ifdef ALBEDO_TEXTURE
    vec3 albedo = texture(u_texture, v_uv).rgb;
#else
    vec3 albedo = v_color;
#endif
    vec3 c = albedo * v_diffuse + v_specular;
#ifdef FLOAT_TARGETS
    out_color = vec4(c, 1.0);
    out_depth = vec4(-v_pos_view.z, 1.0, 0.0, 0.0);
    vec3 n = normalize(v_normal_world);
    out_normal = vec4(dot(v_normal_view, -v_pos_view) < 0.0 ? -n : n, 1.0);
#else
    out_color = vec4(linear_to_srgb(c), 1.0);
#endif
}
