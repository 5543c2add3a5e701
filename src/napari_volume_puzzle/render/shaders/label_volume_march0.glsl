// Label volume ray caster: the level-0 marching loop with block-wise runs,
// inserted at {{level_march}} of label_volume.frag (see visual._march_source).
// Placeholders (syntax: render/_shaders.py): {{faint_runs}}, block: with faint
// context (translucent), the inner loop over faint cubes
// (label_volume_faint_runs.glsl), else nothing; {{composite}}, block: the
// mode's compositing step (label_volume_composite_<mode>.glsl); {{run_guard}},
// block: with per-sample shading, the line that keeps visible samples out of
// runs (their shading varies inside a single-id block), else nothing.
//
// Block-wise runs: the ray visits the occupancy block of each sample.  When
// the block has no visible segment (empty, or all its segments have alpha 0
// in the current colour table) or all its voxels carry one id, every lattice
// sample of the ray inside it has the same colour, and so has every sample in
// the largest aligned cube of 2^s blocks of the same kind around it (s from
// the block texture); the loop takes them as one run of `m` equal samples
// (composited exactly as m single samples, see the composite snippets) and
// jumps to the first lattice sample beyond the cube.  Otherwise it takes one
// sample.  Both cases share one code path (no data-dependent branch around
// the fetches: llvmpipe would run both sides).

// ---- level 0 ----
float end_0 = level_end(0.0, fp_a, fp_b, nsteps);
for (int it = 0; it < MAX_ITER; it++) {
    if (done || i >= end_0)
        break;
    {{faint_runs}}
    float t = (i + 0.5) * h0;
    vec3 p = entry + ray * t;
    vec3 vox = clamp(floor(p + 0.5), vec3(0.0), u_shape - 1.0);
    vec3 blk = clamp(floor(vox / u_block), vec3(0.0), u_occ_shape - 1.0);
    vec3 btc = (blk + 0.5) / u_occ_shape;
    vec4 binfo = texture3D(u_blocks, btc);
    float run = float(binfo.a < 0.999);
    float uid = decode_id(binfo.rgb);
    float id = uid > 0.5 ? uid : decode_id(texture3D(u_index, (vox + 0.5) / u_shape).rgb);
    // samples i .. i_out - 1 have their midpoints inside the run's cube
    // (or, when invisible, inside its column of invisible blocks if that is longer)
    float t_out = t + max(cube_exit(p, vox, ray, inv_ray, run_size(binfo.a)),
                          column_exit(p, blk, ray, inv_ray, dom_axis, texture3D(u_columns, btc).rgb));
    float i_out = max(ceil(t_out / h0 - 0.5), i + 1.0);
    float m = run > 0.5 ? min(i_out, end_0) - i : 1.0;
    // (in an invisible block every id has alpha 0)
    vec4 smp = id < 0.5 ? vec4(0.0) : table_color(id);
    {{run_guard}}
    float smp_n = m;                // equal samples in this run
    float smp_len = m * h0 * len_unit;  // run length, reference thicknesses
    float smp_level = 0.0;
    // mode-specific compositing (translucent or first hit)
    {{composite}}
    i += m;
}
