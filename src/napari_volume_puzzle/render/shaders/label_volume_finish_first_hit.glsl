// Label volume ray caster, mode "first_hit": the output after the marching
// loops, inserted at {{finish}} of label_volume.frag.  Placeholder
// (syntax: render/_shaders.py): {{outline}}, inline: 1.0 with outlines, else 0.0.

if (hit_lev < 0.0)
    discard;
// headlight shading with the normal of the hit segment's surface (the gradient
// of its indicator field, +-f voxels away, f = the hit level's factor)
float shade = boundary_factor(hit_p, exp2(hit_lev), ray, dom_axis, 1.0, {{outline}});
gl_FragColor = vec4((hit_smp.rgb / hit_smp.a) * shade, u_opacity);
depth_point = hit_p;
