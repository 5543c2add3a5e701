// Label volume ray caster: faint context, inserted at {{faint_runs}} of
// label_volume_march0.glsl and label_volume_march.glsl (translucent mode, at
// level 0 and the coarse levels whose voxels nest inside blocks).
// Placeholders (syntax: render/_shaders.py): {{level}}, the level number;
// {{factor}} = 2^level; {{decode}}, block: the decoding of the context texel
// ctx (visual._CONTEXT_DECODE); {{composite}}, block: the translucent
// compositing step without shading (context samples are neither shaded nor
// outlined).
//
// A cube of faint segments only (_textures.block_context) holds one medium:
// the samples of this level's lattice (steps of m) whose midpoints lie in the
// cube, up to the level's end, are one run of that medium.  This inner loop
// takes one faint cube after the other with a single fetch each (the context
// texel) and hands the ray back to the level's full step at the first sample
// that is not faint context; so that step never meets a faint sample.

for (int c_it = 0; c_it < MAX_ITER; c_it++) {
    if (done || i >= end_{{level}})
        break;
    float m = min({{factor}}.0, nsteps - i);
    float t = (i + 0.5 * m) * h0;
    vec3 p = entry + ray * t;
    vec3 c_vox = floor(p + 0.5);
    vec3 c_blk = clamp(floor(c_vox / u_block), vec3(0.0), u_occ_shape - 1.0);
    vec4 ctx = texture3D(u_context, (c_blk + 0.5) / u_occ_shape);
    {{decode}}
    if (faint < 0.5)
        break;
    float c_out = t + cube_exit(p, c_vox, ray, inv_ray, ctx_size);
    float smp_n = clamp(ceil((c_out / h0 - 0.5 * m - i) / m), 1.0, max(ceil((end_{{level}} - i) / m), 1.0));
    vec4 smp = vec4(ctx.rgb * ctx_a, ctx_a);
    float smp_len = smp_n * m * h0 * len_unit;  // run length, reference thicknesses
    float smp_level = {{level}}.0;
    {{composite}}
    i += smp_n * m;
}
if (done || i >= end_{{level}})
    break;
