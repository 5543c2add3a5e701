// Label volume ray caster: fragment stage.
//
// Conventions
// -----------
// * "data coordinates" are level-0 voxel units with x = last array axis;
//   voxel (x, y, z) has its centre at (x, y, z), the box spans -0.5 .. shape - 0.5.
// * Dense ids travel as two bytes (RG8: b samples as 0) up to 65535 dense ids, else
//   three (RGB8), with nearest sampling, and are decoded exactly:
//   id = r + 256 g + 65536 b with each byte = floor(255 v + 0.5).
// * The colour table is a row-major RGBA32F image; dense id d is texel
//   (d mod W, d div W) with W a power of two, so the division is exact.
// * Colours are straight alpha in the table; "alpha" is opacity per unit
//   length of one level-0 voxel.  Sampling works with premultiplied colour.
// * Coarse level l (factor f = 2^l) stores per coarse voxel K (dense id,
//   weight) slots; its sample is the weighted sum of the slots' premultiplied
//   table colours: the transfer function is applied before filtering, and
//   background (the missing weight) contributes nothing.
//
// Assembly (render/_shaders.py): this leading comment block is dropped on
// load; {{name}} is a placeholder, one alone on its line a block (replaced by
// lines indented like it).  Placeholders of this file:
//   {{level_uniforms}}  samplers and shapes of max_gpu_levels coarse levels:
//                       label_volume_level_uniforms.glsl once per level (GLSL
//                       1.20 cannot index sampler arrays with a variable)
//   {{level_march}}     one marching loop per level actually uploaded
//                       (label_volume_march0.glsl, label_volume_march.glsl)
//   {{finish}}          the mode's output (label_volume_finish_<mode>.glsl)
// Boundary shading and outlines (boundary_factor) are compiled in only where
// the variant uses them (see visual._fragment_source).
// $to_camera is vispy's own template variable: vispy fills it with the view's
// transform function when it compiles the program.

uniform sampler3D u_index;        // RG8 / RGB8 dense ids, nearest
uniform vec3 u_shape;             // (X, Y, Z) level-0 voxels
uniform sampler2D u_table;        // RGBA32F colour table, nearest
uniform vec2 u_table_size;        // (W, rows) texels of the table image
uniform sampler3D u_blocks;       // RGBA8 per block: rgb = the id of a single-id block
                                  // (else 0); a = run level s (see run_size) or 255
uniform sampler3D u_columns;      // RGB8 per block: invisible column runs along x, y, z
                                  // (low nibble: towards +, high nibble: towards -)
uniform sampler3D u_context;      // RGBA8 per block: the mean medium of its faint cube
                                  // (rgb straight colour, a = 4 q + cube level), else 0
uniform float u_context_alpha;    // table alpha at or below which a segment is faint
uniform float u_context_steps;    // alpha steps of a context texel (a = 4 q + cube level)
uniform vec3 u_occ_shape;         // (x, y, z) blocks
uniform float u_block;            // block edge in level-0 voxels
uniform float u_relative_step_size;
uniform vec3 u_length_scale;      // opacity unit: reference thicknesses per level-0 voxel
                                  // of ray along x, y, z ((1, 1, 1): per voxel)
uniform float u_opacity;          // global multiplier of the output alpha
uniform float u_threshold;        // first hit: sample alpha must exceed this
uniform float u_forced_level;     // < 0: automatic level from the screen footprint
uniform float u_n_levels;         // number of usable coarse levels

{{level_uniforms}}

varying vec3 v_position;
varying vec4 v_nearpos;
varying vec4 v_farpos;

// accumulated alpha above which a ray stops (early ray termination)
const float OPAQUE = 0.99;
// boundary shading: ambient + diffuse * |cos(normal, view ray)| (sum 1: flat lit)
const float AMBIENT = 0.3;
const float DIFFUSE = 0.7;
// colour factor of an outline sample
const float OUTLINE = 0.4;
// hard bound on loop iterations (a ray takes at most ~ length / step samples)
const int MAX_ITER = 100000;


float decode_id(vec3 rgb) {
    vec3 b = floor(rgb * 255.0 + 0.5);
    return b.r + 256.0 * b.g + 65536.0 * b.b;
}

// premultiplied colour of dense id `id` (> 0)
vec4 table_color(float id) {
    float row = floor(id / u_table_size.x);
    float col = id - row * u_table_size.x;
    vec2 tc = vec2((col + 0.5) / u_table_size.x, (row + 0.5) / u_table_size.y);
    vec4 c = texture2D(u_table, tc);
    return vec4(c.rgb * c.a, c.a);
}

// 1.0 inside the box, 0.0 outside (vispy's shader parser knows no bool functions)
float inside_box(vec3 p) {
    return float(all(greaterThanEqual(p, vec3(-0.5))) && all(lessThan(p, u_shape - 0.5)));
}

// level 0: exact id of the nearest voxel
vec4 sample_level0(vec3 p) {
    vec3 v = clamp(floor(p + 0.5), vec3(0.0), u_shape - 1.0);
    float id = decode_id(texture3D(u_index, (v + 0.5) / u_shape).rgb);
    if (id < 0.5)
        return vec4(0.0);
    return table_color(id);
}

// one mixture slot: weight times the slot's premultiplied colour
vec4 mixture_slot(sampler3D ids, vec3 tc, float w) {
    if (w <= 0.0)
        return vec4(0.0);
    float id = decode_id(texture3D(ids, tc).rgb);
    if (id < 0.5)
        return vec4(0.0);
    return w * table_color(id);
}

// coarse level: weighted sum of the slots of the nearest coarse voxel.
// Slots of coarse voxel (cx, cy, cz): id texels at columns cx * 4G + k,
// weights (RGBA = 4 slots) at columns cx * G + g, G = `groups`.
vec4 sample_mixture(sampler3D ids, sampler3D wts, vec3 lshape, float factor,
                    float groups, vec3 p) {
    vec3 v = floor(p + 0.5);
    vec3 cell = clamp(floor(v / factor), vec3(0.0), lshape - 1.0);
    vec2 tc_yz = (cell.yz + 0.5) / lshape.yz;
    float id_width = lshape.x * groups * 4.0;
    float w_width = lshape.x * groups;
    vec4 acc = vec4(0.0);
    for (int g = 0; g < 4; g++) {
        if (float(g) >= groups)
            break;
        float wcol = cell.x * groups + float(g);
        vec4 w = texture3D(wts, vec3((wcol + 0.5) / w_width, tc_yz));
        float c0 = cell.x * groups * 4.0 + 4.0 * float(g) + 0.5;
        acc += mixture_slot(ids, vec3((c0 + 0.0) / id_width, tc_yz), w.r);
        acc += mixture_slot(ids, vec3((c0 + 1.0) / id_width, tc_yz), w.g);
        acc += mixture_slot(ids, vec3((c0 + 2.0) / id_width, tc_yz), w.b);
        acc += mixture_slot(ids, vec3((c0 + 3.0) / id_width, tc_yz), w.a);
    }
    // rounded weights may sum to slightly more than one
    if (acc.a > 1.0)
        acc /= acc.a;
    return acc;
}

// level-0 dense id at p, 0 outside the box
float id_at(vec3 p) {
    if (inside_box(p) < 0.5)
        return 0.0;
    vec3 v = clamp(floor(p + 0.5), vec3(0.0), u_shape - 1.0);
    return decode_id(texture3D(u_index, (v + 0.5) / u_shape).rgb);
}

// Colour factor of the boundary shading and outline at p.  The normal is the
// central-difference gradient (+-f voxels per axis) of the indicator field of
// the segment at p (1 where the level-0 id equals id_at(p), else 0; 0 outside
// the box): zero inside the segment, the outward normal's opposite at its
// boundary.  shading > 0.5: AMBIENT + DIFFUSE |cos(normal, ray)|, 1 where the
// gradient is zero.  outline > 0.5: times OUTLINE where a neighbour across an
// axis other than the ray's dominant axis `dom` holds another segment (not
// background).  1 where p holds no segment.
float boundary_factor(vec3 p, float f, vec3 ray, vec3 dom, float shading, float outline) {
    float id = id_at(p);
    if (id < 0.5)
        return 1.0;
    vec3 g = vec3(0.0);
    float edge = 0.0;
    for (int d = 0; d < 6; d++) {
        float axis = floor(float(d) * 0.5);
        float sgn = float(d) - 2.0 * axis == 0.0 ? 1.0 : -1.0;
        vec3 e = vec3(float(axis == 0.0), float(axis == 1.0), float(axis == 2.0));
        float nid = id_at(p + sgn * f * e);
        float same = float(abs(nid - id) < 0.5);
        g += sgn * e * same;
        edge = max(edge, (1.0 - same) * float(nid > 0.5) * (1.0 - dot(e, dom)));
    }
    float glen = length(g);
    float s = 1.0;
    if (shading > 0.5 && glen > 0.5)
        s = AMBIENT + DIFFUSE * abs(dot(g, ray)) / glen;
    if (outline > 0.5 && edge > 0.5)
        s *= OUTLINE;
    return s;
}

// distance along `dir` from p to the far side of the cube of `size` voxels
// (a multiple of the block) of the aligned lattice that holds voxel `vox`;
// inv_dir = 1 / max(|dir|, tiny) per axis (vector form: no branches)
float cube_exit(vec3 p, vec3 vox, vec3 dir, vec3 inv_dir, float size) {
    vec3 lo = floor(vox / size) * size - 0.5;
    vec3 gap = mix(p - lo, lo + size - p, step(0.0, dir)) * inv_dir;
    return max(min(gap.x, min(gap.y, gap.z)), 0.0);
}

// distance along `dir` from p to the far side of the column of invisible
// blocks that starts at block `blk` and runs along the ray's dominant axis
// (`dom`, a unit axis vector) in the ray's direction; `cols` = the block's
// u_columns texel.  A visible block has runs 0: the column is the block.
float column_exit(vec3 p, vec3 blk, vec3 dir, vec3 inv_dir, vec3 dom, vec3 cols) {
    vec3 b = floor(cols * 255.0 + 0.5);
    vec3 minus = floor(b / 16.0);
    vec3 plus = b - 16.0 * minus;
    vec3 fwd = step(0.0, dir);
    vec3 ext = dom * mix(minus, plus, fwd);
    vec3 lo = (blk - ext * (1.0 - fwd)) * u_block - 0.5;
    vec3 hi = (blk + 1.0 + ext * fwd) * u_block - 0.5;
    vec3 gap = mix(p - lo, hi - p, fwd) * inv_dir;
    return max(min(gap.x, min(gap.y, gap.z)), 0.0);
}

// edge in voxels of the cube a ray takes as one run from a block whose
// block-texture alpha is `a`: byte s < 255 = the aligned cube of 2^s blocks is
// all invisible or all one single id; 255 = a mixed visible block (not a run)
float run_size(float a) {
    float code = floor(a * 255.0 + 0.5);
    return u_block * exp2(code > 254.5 ? 0.0 : code);
}

// End (exclusive, in lattice positions) of the part of the ray drawn at
// level k or finer.  The level of lattice position i is
// clamp(floor(log2(fp_a + fp_b * i) + 0.5), 0, n_levels) (or the forced
// level), which never decreases along the ray; so level <= k exactly while
// fp_a + fp_b * i < 2^(k + 0.5).
float level_end(float k, float fp_a, float fp_b, float nsteps) {
    if (u_forced_level >= 0.0)
        return min(u_forced_level, u_n_levels) > k ? 0.0 : nsteps;
    if (k >= u_n_levels)
        return nsteps;
    float limit = exp2(k + 0.5);
    if (fp_b <= 0.0)
        return fp_a < limit ? nsteps : 0.0;
    return clamp(ceil((limit - fp_a) / fp_b), 0.0, nsteps);
}

void main() {
    // --- the view ray through this pixel, in data coordinates -------------
    vec3 nearp = v_nearpos.xyz / v_nearpos.w;
    vec3 farp = v_farpos.xyz / v_farpos.w;
    // screen-space derivatives for the level choice; taken before any
    // branch or discard (derivatives need uniform control flow)
    vec3 dnear_x = dFdx(nearp);
    vec3 dnear_y = dFdy(nearp);
    vec3 dfar_x = dFdx(farp);
    vec3 dfar_y = dFdy(farp);
    float ray_len = max(length(farp - nearp), 1e-20);
    vec3 ray = (farp - nearp) / ray_len;
    // reference thicknesses per level-0 voxel of this ray: opacities are per thickness
    float len_unit = length(u_length_scale * ray);

    // --- chord of the ray inside the box, anchored at this surface point ---
    // Walk back from v_position (opposite to the ray) to the box entry; a
    // fragment of a front face has a zero chord and is discarded, so each
    // pixel is shaded once, by the back face.
    vec3 back = -ray;
    float chord = 1e30;
    if (back.x > 0.0) chord = min(chord, (u_shape.x - 0.5 - v_position.x) / back.x);
    if (back.x < 0.0) chord = min(chord, (-0.5 - v_position.x) / back.x);
    if (back.y > 0.0) chord = min(chord, (u_shape.y - 0.5 - v_position.y) / back.y);
    if (back.y < 0.0) chord = min(chord, (-0.5 - v_position.y) / back.y);
    if (back.z > 0.0) chord = min(chord, (u_shape.z - 0.5 - v_position.z) / back.z);
    if (back.z < 0.0) chord = min(chord, (-0.5 - v_position.z) / back.z);
    // the near clipping plane can cut the chord (camera inside the volume)
    float t_exit = dot(v_position - nearp, ray);
    chord = min(chord, t_exit);
    if (chord < 1e-3)
        discard;
    vec3 entry = v_position - ray * chord;
    float t_entry = t_exit - chord;   // distance of the entry from the near plane

    // --- sampling lattice: nsteps equal intervals, samples at midpoints ---
    float nsteps = max(floor(chord / u_relative_step_size + 0.5), 1.0);
    float h0 = chord / nsteps;

    // --- level choice: screen footprint of a pixel, in level-0 voxels ------
    // The footprint grows linearly from the near to the far plane (constant
    // for orthographic views); it is evaluated at each sample.
    float fp_near = max(length(dnear_x), length(dnear_y));
    float fp_far = max(length(dfar_x), length(dfar_y));
    // footprint at lattice position i: fp_a + fp_b * (i + 0.5)
    float fp_b = (fp_far - fp_near) * h0 / ray_len;
    float fp_a = fp_near + (fp_far - fp_near) * t_entry / ray_len + 0.5 * fp_b;

    vec4 acc = vec4(0.0);          // premultiplied, front to back
    vec3 depth_point = vec3(0.0);
    bool done = false;             // ray terminated (opaque) or hit (first hit)
    float hit_lev = -1.0;
    vec3 hit_p = vec3(0.0);
    vec4 hit_smp = vec4(0.0);
    float i = 0.0;                 // start of the current interval, in h0 units
    vec3 inv_ray = 1.0 / max(abs(ray), vec3(1e-20));
    vec3 abs_ray = abs(ray);
    vec3 dom_axis = abs_ray.x >= max(abs_ray.y, abs_ray.z) ? vec3(1.0, 0.0, 0.0)
                  : (abs_ray.y >= abs_ray.z ? vec3(0.0, 1.0, 0.0) : vec3(0.0, 0.0, 1.0));

    // One marching loop per level, in order of increasing level: the level
    // of a sample never decreases along a ray, so each loop takes over where
    // the previous one stopped.  Keeping the level fixed inside a loop keeps
    // the other levels' texture fetches out of it (software rasterisers run
    // both sides of a data-dependent branch).
    {{level_march}}

    // mode-specific output
    {{finish}}

    vec4 cam = $to_camera(vec4(depth_point, 1.0));
    gl_FragDepth = clamp((cam.z / cam.w + 1.0) * 0.5, 0.0, 1.0);
}
