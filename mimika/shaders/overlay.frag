#version 430
// Overlays: colour from overlay.vert. FLOAT_TARGETS as in mesh.frag.
#include "common.glsl"

in vec3 v_color;
in float v_depth;

layout(location = 0) out vec4 out_color;
#ifdef FLOAT_TARGETS
layout(location = 1) out vec4 out_depth;
layout(location = 2) out vec4 out_normal;
#endif

void main() {
#ifdef FLOAT_TARGETS
    out_color = vec4(v_color, 1.0);
    out_depth = vec4(v_depth, 1.0, 0.0, 0.0);
    out_normal = vec4(0.0);
#else
    out_color = vec4(linear_to_srgb(v_color), 1.0);
#endif
}
