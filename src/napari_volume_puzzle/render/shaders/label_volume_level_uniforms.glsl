// Label volume ray caster: the uniforms of one coarse level, inserted at
// {{level_uniforms}} of label_volume.frag once per level 1..max_gpu_levels.
// Placeholder: {{level}} (the level number).

uniform sampler3D u_ids_{{level}};     // level {{level}}: RG8 / RGB8 slot ids
uniform sampler3D u_wts_{{level}};     // level {{level}}: RGBA8 slot weights
uniform vec3 u_lshape_{{level}};       // level {{level}}: (x, y, z) coarse voxels
uniform float u_groups_{{level}};      // level {{level}}: slots / 4
