// Label volume ray caster: the per-mode snippets.  Python splits this file at
// the "//== name" lines: "composite" goes into every marching loop, "finish"
// after them (the "finish" template snippet of label_volume.frag).

//== translucent composite
// front-to-back compositing of premultiplied colour, opacity corrected for
// the interval length: a_step = 1 - (1 - a)^length
// (smp_len = the whole run of smp_n equal samples: one step of the summed
// length equals smp_n single steps; a run is cut at the sample after which a
// sample-by-sample march would stop)
if (smp.a > 0.0) {
    float len = smp_len;
    if (smp_n > 1.0 && smp.a < 1.0) {
        float per = smp_len / smp_n;
        float k = floor(log((1.0 - OPAQUE) / (1.0 - acc.a)) / min(per * log(1.0 - smp.a), -1e-30)) + 1.0;
        len = per * clamp(k, 1.0, smp_n);
    }
    float a_step = smp.a >= 1.0 ? 1.0 : 1.0 - pow(1.0 - smp.a, len);
    if (acc.a <= 0.0)
        depth_point = p;
    acc.rgb += (1.0 - acc.a) * (a_step / smp.a) * smp.rgb;
    acc.a += (1.0 - acc.a) * a_step;
    done = acc.a > OPAQUE;
}

//== translucent finish
if (acc.a <= 0.0)
    discard;
gl_FragColor = vec4(acc.rgb / acc.a, acc.a * u_opacity);

//== first_hit composite
// the first sample whose alpha exceeds the threshold (of a run: its first
// sample, all are equal); shaded after the loops
if (smp.a > u_threshold) {
    hit_lev = smp_level;
    hit_p = p;
    hit_smp = smp;
    done = true;
}

//== first_hit finish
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
