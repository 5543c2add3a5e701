// Label volume ray caster, mode "translucent" with boundary shading or
// outlines: scales the sample's premultiplied colour, inserted at {{shade}} of
// label_volume_composite_translucent.glsl.  Placeholders (syntax:
// render/_shaders.py), inline: {{shading}} and {{outline}}, 1.0 or 0.0.

smp.rgb *= boundary_factor(p, exp2(smp_level), ray, dom_axis, {{shading}}, {{outline}});
