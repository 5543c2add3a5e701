// Label volume ray caster: faint context in a coarse level's marching loop,
// inserted at {{context}} of label_volume_march.glsl where the level's voxels
// nest inside blocks (translucent mode).  Placeholder (syntax:
// render/_shaders.py): {{level}}, the level number; {{decode}}, block: the
// decoding of the context texel ctx (visual._CONTEXT_DECODE).
//
// A cube of faint segments only (_textures.block_context) holds one medium: the
// c_n samples of this level's lattice whose midpoints lie in the cube (at most
// up to the level's end) are one run of that medium, as at level 0.

vec3 c_vox = floor(p + 0.5);
vec3 c_blk = clamp(floor(c_vox / u_block), vec3(0.0), u_occ_shape - 1.0);
vec4 ctx = texture3D(u_context, (c_blk + 0.5) / u_occ_shape);
{{decode}}
float c_out = t + cube_exit(p, c_vox, ray, inv_ray, ctx_size);
float c_n = clamp(ceil((c_out / h0 - 0.5 * m - i) / m), 1.0, max(ceil((end_{{level}} - i) / m), 1.0));
