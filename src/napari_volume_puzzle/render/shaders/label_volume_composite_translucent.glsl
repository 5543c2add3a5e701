// Label volume ray caster, mode "translucent": the compositing step, inserted
// at {{composite}} of label_volume_march0.glsl and label_volume_march.glsl
// (every marching loop).  Placeholder (syntax: render/_shaders.py):
// {{shade}}, block: the boundary shading / outline of the sample's colour
// (label_volume_shade_translucent.glsl) or nothing.

// front-to-back compositing of premultiplied colour, opacity corrected for
// the interval length (in reference thicknesses): a_step = 1 - (1 - a)^length
// (smp_len = the whole run of smp_n equal samples: one step of the summed
// length equals smp_n single steps; a run is cut at the sample after which a
// sample-by-sample march would stop)
if (smp.a > 0.0) {
    {{shade}}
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
