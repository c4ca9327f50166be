// Shared helpers: sRGB transfer functions (IEC 61966-2-1) and the three-light rig.

vec3 srgb_to_linear(vec3 c) {
    return mix(c / 12.92, pow((c + 0.055) / 1.055, vec3(2.4)), step(0.04045, c));
}

vec3 linear_to_srgb(vec3 c) {
    c = clamp(c, 0.0, 1.0);
    return mix(c * 12.92, 1.055 * pow(c, vec3(1.0 / 2.4)) - 0.055, step(0.0031308, c));
}

// Three directional lights (key, fill, rim) in view space: direction towards the light and
// linear radiance. Lambert diffuse plus a soft Blinn-Phong highlight on the key light.
uniform vec3 u_light_dir[3];
uniform vec3 u_light_color[3];
uniform vec3 u_ambient;
uniform float u_specular;

vec3 shade(vec3 albedo, vec3 n_view, vec3 p_view) {
    vec3 n = normalize(n_view);
    vec3 v = normalize(-p_view);
    if (dot(n, v) < 0.0) n = -n;  // back faces lit like front faces
    vec3 c = u_ambient * albedo;
    for (int i = 0; i < 3; ++i) {
        vec3 l = normalize(u_light_dir[i]);
        float ndl = max(dot(n, l), 0.0);
        c += albedo * u_light_color[i] * ndl;
    }
    vec3 h = normalize(normalize(u_light_dir[0]) + v);
    float spec = pow(max(dot(n, h), 0.0), 32.0) * step(0.0, dot(n, normalize(u_light_dir[0])));
    c += u_specular * u_light_color[0] * spec;
    return c;
}
