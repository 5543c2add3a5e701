// Label volume ray caster: the marching loop of one level, inserted at
// {{level_march}} of label_volume.frag once per level (see
// visual._march_source).  Placeholders (syntax: render/_shaders.py):
//   {{level}}       the level number; {{factor}} = 2^level
//   {{sample}}      the sample expression of this level at point p
//   {{faint_runs}}  block: with faint context where the level's voxels nest
//                   inside blocks (translucent), the inner loop over faint
//                   cubes (label_volume_faint_runs.glsl), else nothing
//   {{skip}}        block: the empty-space skipping (label_volume_skip.glsl)
//                   where the level's voxels nest inside blocks, else nothing
//   {{composite}}   block: the mode's compositing step
//                   (label_volume_composite_<mode>.glsl)

// ---- level {{level}} (factor {{factor}}) ----
float end_{{level}} = level_end({{level}}.0, fp_a, fp_b, nsteps);
for (int it = 0; it < MAX_ITER; it++) {
    if (done || i >= end_{{level}})
        break;
    {{faint_runs}}
    // coarse samples take proportionally longer steps
    float m = min({{factor}}.0, nsteps - i);
    float t = (i + 0.5 * m) * h0;
    vec3 p = entry + ray * t;
    {{skip}}
    vec4 smp = {{sample}};
    float smp_n = 1.0;
    float smp_len = m * h0 * len_unit;  // interval length, reference thicknesses
    float smp_level = {{level}}.0;
    // mode-specific compositing (translucent or first hit)
    {{composite}}
    i += m;
}
