#version 430
// Draw pass: the frame's positions and normals come from storage buffers indexed by rig
// vertex (filled by the CPU path or by skin.vert + normals.comp); UVs are per render vertex.
// Lighting is evaluated here (see common.glsl). FLOAT_TARGETS (see mesh.frag) also passes the
// view-space position and the view and world normals for the depth and normal targets.
// Outputs are interpolated at the centroid of the covered samples: with MSAA, a pixel centre
// outside a silhouette triangle would extrapolate them (negative colours, specks at edges).
#include "common.glsl"
layout(std430, binding = 0) readonly buffer Positions { float P[]; };
layout(std430, binding = 4) readonly buffer Normals { float N[]; };
#ifdef NECK_BLEND
// Neck blend (mimika.engine.neck): per rig vertex its rest position about the neck pivot and its
// body weight b; the body keeps its orientation, so p' = M p + b (q - R q), n' = (1 - b) R n + b n.
layout(std430, binding = 5) readonly buffer Neck { vec4 K[]; };
#endif

uniform mat4 u_model;   // head transform (head space -> scene), rigid
uniform mat4 u_view;
uniform mat4 u_proj;

in int in_vertex;
in vec2 in_uv;
in vec3 in_color;

centroid out vec2 v_uv;
centroid out vec3 v_color;
centroid out vec3 v_diffuse;
centroid out vec3 v_specular;
#ifdef FLOAT_TARGETS
centroid out vec3 v_pos_view;
centroid out vec3 v_normal_view;
centroid out vec3 v_normal_world;
#endif

void main() {
    vec3 p = vec3(P[3 * in_vertex], P[3 * in_vertex + 1], P[3 * in_vertex + 2]);
    vec3 n = vec3(N[3 * in_vertex], N[3 * in_vertex + 1], N[3 * in_vertex + 2]);
    vec4 pw = u_model * vec4(p, 1.0);
    vec3 nw = mat3(u_model) * n;
#ifdef NECK_BLEND
    vec4 k = K[in_vertex];
    pw.xyz += k.w * (k.xyz - mat3(u_model) * k.xyz);
    nw = (1.0 - k.w) * nw + k.w * n;
#endif
    vec4 pv = u_view * pw;
    vec3 nv = mat3(u_view) * nw;
    light_terms(nv, pv.xyz, v_diffuse, v_specular);
    v_uv = in_uv;
    v_color = in_color;
#ifdef FLOAT_TARGETS
    v_pos_view = pv.xyz;
    v_normal_view = nv;
    v_normal_world = nw;
#endif
    gl_Position = u_proj * pv;
}
