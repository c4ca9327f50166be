// Shared helpers: sRGB encoding and the three-light rig, written to be cheap on a software
// rasteriser (no loops, no branches, no pow).

// Linear -> sRGB (IEC 61966-2-1) without pow: c^(1/2.4) is fitted by least squares on
// sqrt(c), c^(1/4), c^(1/8) and c over (0.0031308, 1]. Largest error 1.4e-4 (0.014/255): at
// most one 8-bit step away from the exact curve (rounding ties), on 0.3 % of the values.
vec3 linear_to_srgb(vec3 c) {
    c = clamp(c, 0.0, 1.0);
    vec3 s1 = sqrt(c);
    vec3 s2 = sqrt(s1);
    vec3 s3 = sqrt(s2);
    vec3 hi = 0.64456021 * s1 + 0.70994621 * s2 - 0.33605188 * s3 - 0.01848585 * c;
    return mix(c * 12.92, hi, step(0.0031308, c));
}

// Three directional lights (key, fill, rim) in view space. Column i of u_light_dirs is the unit
// direction towards light i, column i of u_light_colors its linear radiance (key = column 0).
// Lambert diffuse on all three plus a soft Blinn-Phong highlight (exponent 32) on the key.
// Evaluated per vertex (Gouraud) by the surface and the marker spheres: on a software
// rasteriser every per-fragment operation is paid per MSAA sample, and at 720p the scan's
// triangles are a few pixels wide, so the interpolated lighting differs only at silhouettes.
uniform mat3 u_light_dirs;
uniform mat3 u_light_colors;
uniform vec3 u_ambient;
uniform float u_specular;

// colour = albedo * diffuse + specular
void light_terms(vec3 n_view, vec3 p_view, out vec3 diffuse, out vec3 specular) {
    vec3 n = normalize(n_view);
    vec3 v = normalize(-p_view);
    n = dot(n, v) < 0.0 ? -n : n;  // back faces lit like front faces (a select, not a branch)
    vec3 ndl = n * u_light_dirs;   // (n . l_0, n . l_1, n . l_2)
    diffuse = u_ambient + u_light_colors * max(ndl, 0.0);
    vec3 h = normalize(u_light_dirs[0] + v);
    float s = max(dot(n, h), 0.0);
    s *= s; s *= s; s *= s; s *= s; s *= s;  // s^32
    specular = (u_specular * s * step(0.0, ndl.x)) * u_light_colors[0];
}
