#version 430
// Overlays (marker spheres, instanced; marker triangulation lines), already in scene space.
uniform mat4 u_view;
uniform mat4 u_proj;
uniform float u_radius;

in vec3 in_pos;       // unit-sphere vertex, or a line end point when u_radius == 0
in vec3 in_center;    // per instance
in vec3 in_color;     // per instance

out vec3 v_color;
out vec3 v_normal_view;
out vec3 v_pos_view;

void main() {
    vec3 p = in_center + u_radius * in_pos;
    vec4 pv = u_view * vec4(p, 1.0);
    v_pos_view = pv.xyz;
    v_normal_view = mat3(u_view) * in_pos;
    v_color = in_color;
    gl_Position = u_proj * pv;
}
