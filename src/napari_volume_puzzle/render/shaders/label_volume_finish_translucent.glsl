// Label volume ray caster, mode "translucent": the output after the marching
// loops, inserted at {{finish}} of label_volume.frag.  No placeholders.

if (acc.a <= 0.0)
    discard;
gl_FragColor = vec4(acc.rgb / acc.a, acc.a * u_opacity);
