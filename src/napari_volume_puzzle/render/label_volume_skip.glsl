// Label volume ray caster: empty-space skipping inside a marching loop
// (inlined by Python at the //@SKIP line of label_volume_march.glsl).
        // empty-space skipping: a block without any visible segment (empty,
        // or all its segments at alpha 0; levels whose voxels nest inside
        // blocks), together with the largest invisible aligned cube around it
        vec3 vox = floor(p + 0.5);
        vec3 blk = clamp(floor(vox / u_block), vec3(0.0), u_occ_shape - 1.0);
        float b_a = texture3D(u_blocks, (blk + 0.5) / u_occ_shape).a;
        if (b_a < 0.999) {
            float t_out = t + cube_exit(p, vox, ray, inv_ray, skip_size(b_a));
            // next lattice interval whose midpoint lies beyond the cube
            i = max(ceil(t_out / h0 - 0.5), i + 1.0);
            continue;
        }
