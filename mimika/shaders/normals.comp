#version 430
// Smooth per-vertex normals: the sum of the area-weighted normals of the faces around each
// vertex (a CSR vertex-face incidence), normalised. The same sum as mimika.render.normals.
layout(local_size_x = 64) in;
layout(std430, binding = 0) readonly buffer Positions { float P[]; };
layout(std430, binding = 1) readonly buffer Faces { int Fc[]; };
layout(std430, binding = 2) readonly buffer Offsets { int Off[]; };
layout(std430, binding = 3) readonly buffer Incident { int Inc[]; };
layout(std430, binding = 4) writeonly buffer Normals { float N[]; };
uniform int u_n;

vec3 pos(int i) { return vec3(P[3 * i], P[3 * i + 1], P[3 * i + 2]); }

void main() {
    int v = int(gl_GlobalInvocationID.x);
    if (v >= u_n) return;
    vec3 s = vec3(0.0);
    for (int j = Off[v]; j < Off[v + 1]; ++j) {
        int f = Inc[j];
        vec3 a = pos(Fc[3 * f]);
        vec3 b = pos(Fc[3 * f + 1]);
        vec3 c = pos(Fc[3 * f + 2]);
        vec3 c2 = cross(b - a, c - a);  // |cross| = 2 area
        // a face with a NaN corner (a missing marker's) adds nothing
        s += any(isnan(c2)) || any(isinf(c2)) ? vec3(0.0) : c2;
    }
    float len = length(s);
    s = len > 0.0 ? s / len : vec3(0.0, 0.0, 1.0);
    N[3 * v] = s.x; N[3 * v + 1] = s.y; N[3 * v + 2] = s.z;
}
