// Label volume ray caster, mode "first_hit": the compositing step, inserted
// at {{composite}} of label_volume_march0.glsl and label_volume_march.glsl
// (every marching loop).  No placeholders.

// the first sample whose alpha exceeds the threshold (of a run: its first
// sample, all are equal); shaded after the loops
if (smp.a > u_threshold) {
    hit_lev = smp_level;
    hit_p = p;
    hit_smp = smp;
    done = true;
}
