// Label volume ray caster: empty-space skipping inside a coarse level's
// marching loop, inserted at {{skip}} of label_volume_march.glsl.  No
// placeholders.

// empty-space skipping: a block without any visible segment (empty,
// or all its segments at alpha 0; levels whose voxels nest inside
// blocks), together with the largest invisible aligned cube around it
// (single-id blocks are not skipped here, even when invisible)
vec3 vox = floor(p + 0.5);
vec3 blk = clamp(floor(vox / u_block), vec3(0.0), u_occ_shape - 1.0);
vec4 b_info = texture3D(u_blocks, (blk + 0.5) / u_occ_shape);
// a run that is not a single-id one: invisible (with its cube level; an invisible
// block in a faint-context cube was taken by the faint runs before)
if (b_info.a < 0.999 && decode_id(b_info.rgb) < 0.5) {
    float t_out = t + cube_exit(p, vox, ray, inv_ray, run_size(b_info.a));
    // next interval of this level's lattice (steps of m) whose midpoint
    // lies beyond the cube
    i += max(ceil((t_out / h0 - 0.5 * m - i) / m), 1.0) * m;
    continue;
}
