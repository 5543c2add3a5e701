// Label volume ray caster, mode "first_hit": the output after the marching
// loops, inserted at {{finish}} of label_volume.frag.  No placeholders.

if (hit_lev < 0.0)
    discard;
// shade with the central-difference gradient of the level-0 alpha, taken
// +-f voxels away (f = the hit level's factor); level 0 only, so the six
// lookups stay cheap (a loop rather than six inlined calls keeps the shader small)
float f = exp2(hit_lev);
vec3 g = vec3(0.0);
for (int d = 0; d < 6; d++) {
    float axis = floor(float(d) * 0.5);
    float sgn = float(d) - 2.0 * axis == 0.0 ? 1.0 : -1.0;
    vec3 e = vec3(float(axis == 0.0), float(axis == 1.0), float(axis == 2.0));
    g += sgn * e * alpha_at(hit_p + sgn * f * e);
}
float glen = length(g);
float shade = glen > 1e-6 ? AMBIENT + DIFFUSE * abs(dot(g / glen, ray)) : AMBIENT + DIFFUSE;
gl_FragColor = vec4((hit_smp.rgb / hit_smp.a) * shade, u_opacity);
depth_point = hit_p;
