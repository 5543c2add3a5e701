// Label volume ray caster: empty-space skipping inside a marching loop
// (inlined by Python at the //@SKIP line of label_volume_march.glsl).
        // empty-space skipping: a block without any visible segment (empty,
        // or all its segments at alpha 0; levels whose voxels nest inside blocks)
        vec3 blk = clamp(floor(floor(p + 0.5) / u_block), vec3(0.0), u_occ_shape - 1.0);
        if (texture3D(u_blocks, (blk + 0.5) / u_occ_shape).a < 0.5) {
            float t_out = t + block_exit(p, ray, inv_ray, blk);
            // next lattice interval whose midpoint lies beyond the block
            i = max(ceil(t_out / h0 - 0.5), i + 1.0);
            continue;
        }
