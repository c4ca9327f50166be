#version 430
// Overlays (marker spheres, instanced; marker triangulation lines), already in scene space.
// Spheres are lit per vertex (common.glsl); lines (u_lit false) take their colour as it is.
#include "common.glsl"
uniform mat4 u_view;
uniform mat4 u_proj;
uniform float u_radius;
uniform bool u_lit;

in vec3 in_pos;       // unit-sphere vertex, or a line end point
in vec3 in_center;    // per instance
in vec3 in_color;     // per instance

centroid out vec3 v_color;  // linear

void main() {
    vec3 p = in_center + u_radius * in_pos;
    vec4 pv = u_view * vec4(p, 1.0);
    vec3 diffuse, specular;
    light_terms(mat3(u_view) * in_pos, pv.xyz, diffuse, specular);
    v_color = u_lit ? in_color * diffuse + specular : in_color;
    gl_Position = u_proj * pv;
}
