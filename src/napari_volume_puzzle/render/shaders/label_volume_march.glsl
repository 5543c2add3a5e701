// Label volume ray caster: the marching loop of one level, inlined into
// label_volume.frag once per level by Python (see visual._fragment_source).
// Placeholders: LEVEL (level number), FACTOR (2^LEVEL), SAMPLE (the sample
// expression for this level at point p), a line //@SKIP replaced by the
// empty-space skipping block where the level's voxels nest inside blocks, and
// a line //@COMPOSITE replaced by the mode's compositing step.
    // ---- level LEVEL (factor FACTOR) ----
    float end_LEVEL = level_end(LEVEL.0, fp_a, fp_b, nsteps);
    for (int it = 0; it < MAX_ITER; it++) {
        if (done || i >= end_LEVEL)
            break;
        // coarse samples take proportionally longer steps
        float m = min(FACTOR.0, nsteps - i);
        float t = (i + 0.5 * m) * h0;
        vec3 p = entry + ray * t;
//@SKIP
        vec4 smp = SAMPLE;
        float smp_n = 1.0;              // one sample (runs are a level-0 thing)
        float smp_len = m * h0;         // interval length, level-0 voxels
        float smp_level = LEVEL.0;
        // mode-specific compositing (translucent or first hit)
//@COMPOSITE
        i += m;
    }
