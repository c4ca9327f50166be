// Eq. 8 (Peszor et al.): p_f = p_0 + sum_k w_k (m_{k,f} - m_{k,0}), six influences per vertex.
// The frame's marker displacements m_f - m_0 are the texels of a (m, 1) RGB32F texture.
uniform sampler2D u_disp;

vec3 disp_of(int k, float w) {
    // A zero weight contributes nothing, even where the displacement is NaN (as on the CPU,
    // where zero weights are not stored in the sparse matrix).
    return w != 0.0 ? w * texelFetch(u_disp, ivec2(k, 0), 0).xyz : vec3(0.0);
}

vec3 skin(vec3 p0, ivec3 i0, ivec3 i1, vec3 w0, vec3 w1) {
    vec3 d = disp_of(i0.x, w0.x) + disp_of(i0.y, w0.y) + disp_of(i0.z, w0.z)
           + disp_of(i1.x, w1.x) + disp_of(i1.y, w1.y) + disp_of(i1.z, w1.z);
    return p0 + d;
}
