#version 430
// The 8-bit frame, once per pixel, into an sRGB target with FRAMEBUFFER_SRGB on (GL encodes the
// linear result). u_color is read as linear colour: the 8-bit pass's target is an sRGB texture
// (the sampler decodes what the surface shader encoded), the float pass's is linear float.
// Compile-time options:
//   MULTISAMPLE  u_color is multisample: all its samples (as many as the driver gave, which may
//                be more than asked) are averaged in linear light, premultiplied.
//   STRAIGHT     u_color holds straight colour and its alpha per sample (the 8-bit pass, whose
//                background is stored as given, so 8-bit rounding is not divided by a small
//                alpha); otherwise premultiplied (the float pass).
// Then premultiplied -> straight alpha (PNG's; colour 0 where alpha is 0).
#ifdef MULTISAMPLE
#extension GL_ARB_shader_texture_image_samples : require
uniform sampler2DMS u_color;
#else
uniform sampler2D u_color;
#endif

out vec4 out_color;

vec4 premultiplied(vec4 s) {
#ifdef STRAIGHT
    return vec4(s.rgb * s.a, s.a);
#else
    return s;
#endif
}

void main() {
    ivec2 p = ivec2(gl_FragCoord.xy);
#ifdef MULTISAMPLE
    int n = textureSamples(u_color);
    vec4 c = vec4(0.0);
    for (int i = 0; i < n; ++i) {
        c += premultiplied(texelFetch(u_color, p, i));
    }
    c /= float(n);
#else
    vec4 c = premultiplied(texelFetch(u_color, p, 0));
#endif
    float a = clamp(c.a, 0.0, 1.0);
    out_color = vec4(clamp(a > 0.0 ? c.rgb / a : vec3(0.0), 0.0, 1.0), a);
}
