#version 430
// The 8-bit frame, once per pixel. u_color is read as linear colour: the 8-bit pass's target is
// an sRGB texture (the sampler decodes what the surface shader encoded), the float pass's is
// linear. SAMPLES n: u_color is multisample and its n samples are averaged (in linear light).
// Premultiplied -> straight alpha (PNG's; colour 0 where alpha is 0); the output target is sRGB
// with FRAMEBUFFER_SRGB on, so GL encodes the linear result once per pixel.
#ifdef SAMPLES
uniform sampler2DMS u_color;
#else
uniform sampler2D u_color;
#endif

out vec4 out_color;

void main() {
    ivec2 p = ivec2(gl_FragCoord.xy);
#ifdef SAMPLES
    vec4 c = vec4(0.0);
    for (int i = 0; i < SAMPLES; ++i) {
        c += texelFetch(u_color, p, i);
    }
    c /= float(SAMPLES);
#else
    vec4 c = texelFetch(u_color, p, 0);
#endif
    float a = clamp(c.a, 0.0, 1.0);
    out_color = vec4(clamp(a > 0.0 ? c.rgb / a : vec3(0.0), 0.0, 1.0), a);
}
