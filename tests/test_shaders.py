"""Shader assembly: the placeholder expander, and every shader variant compiles and links.

The expander tests are pure Python.  The GL test builds each variant (mode x
uploaded levels x block skipping) the way the visual does, from data, draws it
in a real OpenGL context and relies on vispy raising on a compile or link error;
it needs an X display (Xvfb) and fails, never skips, without one.
"""

from __future__ import annotations

import re
from importlib import resources

import numpy as np
import pytest

from napari_volume_puzzle.render import _textures as tx
from napari_volume_puzzle.render._shaders import expand, load
from napari_volume_puzzle.render.visual import MODES, _fragment_source

MAX_LEVELS = 3  # the visual's default max_gpu_levels
VARIANTS = [(mode, n, skip) for mode in MODES for n in range(MAX_LEVELS + 1) for skip in (True, False)]


# ------------------------------------------------------------------------ the expander
def test_inline_values_replace_every_occurrence():
    out = expand("float end_{{level}} = f({{level}}.0, {{name}});\n", level=3, name="x_y")
    assert out == "float end_3 = f(3.0, x_y);\n"


def test_block_value_takes_the_placeholder_indentation():
    template = "void main() {\n    {{body}}\n    done();\n}\n"
    out = expand(template, body="if (a) {\n    b();\n\n}")
    assert out == "void main() {\n    if (a) {\n        b();\n\n    }\n    done();\n}\n"


def test_block_with_empty_value_leaves_no_line():
    assert expand("a;\n\t{{skip}}\nb;", skip="") == "a;\nb;"


def test_unreplaced_placeholder_raises_and_names_it():
    with pytest.raises(ValueError, match=r"no value for \{\{factor\}\}"):
        expand("x = {{level}} * {{factor}};", level=1)


def test_unknown_value_raises_and_names_it():
    with pytest.raises(ValueError, match=r"no placeholder \{\{levle\}\}"):
        expand("x = {{level}};", level=1, levle=2)


def test_missing_and_unknown_are_reported_together():
    with pytest.raises(ValueError, match=r"no value for \{\{b\}\}.*no placeholder \{\{c\}\}"):
        expand("{{a}} {{b}}", a="1", c="3")


def test_multi_line_value_for_an_inline_placeholder_raises():
    with pytest.raises(ValueError, match=r"\{\{smp\}\} is inline"):
        expand("vec4 s = {{smp}};", smp="a\nb")


def test_malformed_placeholders_raise():
    with pytest.raises(ValueError, match="malformed placeholder"):
        expand("x = {{ level }};")
    with pytest.raises(ValueError, match="malformed placeholder"):
        expand("x = {{level}} + {{2d}};", level=1)


def test_a_value_still_holding_a_placeholder_raises():
    with pytest.raises(ValueError, match=r"\{\{body\}\} still holds a placeholder"):
        expand("{{body}}", body="x = {{level}};")


def test_values_must_be_text_or_int():
    with pytest.raises(TypeError):
        expand("{{a}}", a=1.5)
    with pytest.raises(TypeError):
        expand("{{a}}", a=True)


def test_upper_case_words_and_vispy_variables_are_left_alone():
    # the words the old assembly replaced blindly, in code and in comments
    template = (
        "// LEVEL FACTOR SAMPLE: level factor sample\n"
        "float LEVEL_x = SAMPLE_y; // level {{level}} of LEVEL\n"
        "vec4 c = $to_camera(p);\n"
    )
    out = expand(template, level=2)
    assert out == (
        "// LEVEL FACTOR SAMPLE: level factor sample\n"
        "float LEVEL_x = SAMPLE_y; // level 2 of LEVEL\n"
        "vec4 c = $to_camera(p);\n"
    )


def test_values_are_inserted_verbatim_not_expanded_again():
    # a value may contain braces of its own (e.g. a GLSL block) and "{{" only as an error
    out = expand("{{a}} {{b}}", a="{x}", b="}")
    assert out == "{x} }"


def test_load_drops_only_the_leading_comment_block():
    code = load("label_volume_march.glsl")
    assert code.startswith("// ---- level {{level}} (factor {{factor}}) ----\n")
    assert "Placeholders" not in code


# ------------------------------------------------------- the shader files as filled
def test_every_shader_file_is_used_and_every_placeholder_is_filled():
    files = {p.name for p in resources.files("napari_volume_puzzle.render").joinpath("shaders").iterdir()}
    used = {"label_volume.vert", "label_volume.frag", "label_volume_level_uniforms.glsl"}
    used |= {"label_volume_march.glsl", "label_volume_march0.glsl", "label_volume_skip.glsl"}
    used |= {f"label_volume_{kind}_{mode}.glsl" for kind in ("composite", "finish") for mode in MODES}
    used |= {"label_volume_shade_translucent.glsl", "label_volume_faint_runs.glsl"}
    assert files == used
    for mode, n, skip in VARIANTS:
        for shading, outline, context in [
            (False, False, False),
            (True, False, True),
            (False, True, False),
            (True, True, True),
        ]:
            code = _fragment_source(mode, n, skip, MAX_LEVELS, shading=shading, outline=outline, context=context)
            assert "{{" not in code and "}}" not in code
            # what is left for vispy: its transform hook only
            assert set(re.findall(r"\$(\w+)", code)) == {"to_camera"}
    vert = expand(load("label_volume.vert"))
    assert set(re.findall(r"\$(\w+)", vert)) == {"to_camera", "from_camera", "transform"}


@pytest.mark.parametrize(("mode", "n", "skip"), VARIANTS)
def test_variant_structure(mode, n, skip):
    """Loops, skipping blocks and level samplers as the variant asks, counted in the source."""
    code = _fragment_source(mode, n, skip, MAX_LEVELS)
    body = re.sub(r"//[^\n]*", "", code)
    # one marching loop per level 0..n, in order
    ends = re.findall(r"float end_(\d+) = level_end\((\d+)\.0,", body)
    assert ends == [(str(lv), str(lv)) for lv in range(n + 1)]
    # level 0 runs block-wise only with skipping; coarse levels sample their own textures
    assert ("binfo = texture3D(u_blocks" in body) == skip
    assert body.count("smp = sample_level0(p);") == (0 if skip else 1)
    assert "texture3D(u_context" not in body
    # faint context (translucent): one inner loop of faint runs per level whose voxels
    # nest inside blocks, the only place that fetches a block's medium; the level's own
    # step is as without context
    ctx = re.sub(r"//[^\n]*", "", _fragment_source(mode, n, skip, MAX_LEVELS, context=True))
    nests = len([lv for lv in range(n + 1) if 2**lv <= tx.OCCUPANCY_BLOCK])
    assert ctx.count("texture3D(u_context") == (nests if mode == "translucent" else 0)
    assert ctx.count("for (int c_it = 0;") == (nests if mode == "translucent" else 0)
    assert ("binfo = texture3D(u_blocks" in ctx) == skip
    assert ctx.count("smp = sample_level0(p);") == (0 if skip else 1)
    for lv in range(1, n + 1):
        assert f"sample_mixture(u_ids_{lv}, u_wts_{lv}, u_lshape_{lv}, {2**lv}.0, u_groups_{lv}, p)" in body
    # skipping at the coarse levels whose voxels nest inside one block
    nested = [lv for lv in range(1, n + 1) if 2**lv <= tx.OCCUPANCY_BLOCK]
    assert body.count("b_info = texture3D(u_blocks") == (len(nested) if skip else 0)
    # samplers of all max_gpu_levels levels are declared, no more
    declared = re.findall(r"uniform sampler3D u_ids_(\d+);", body)
    assert declared == [str(lv) for lv in range(1, MAX_LEVELS + 1)]
    # the mode's compositing in every loop and its output once
    marker = "acc.a += (1.0 - acc.a) * a_step;" if mode == "translucent" else "hit_lev = smp_level;"
    assert body.count(marker) == n + 1
    assert body.count("gl_FragColor =") == 1


def test_fragment_source_rejects_bad_variants():
    with pytest.raises(ValueError, match="mode"):
        _fragment_source("mip", 0, True, MAX_LEVELS)
    with pytest.raises(ValueError, match="n_levels"):
        _fragment_source("translucent", MAX_LEVELS + 1, True, MAX_LEVELS)


# --------------------------------------------------------------- GL: compile and link
@pytest.fixture(scope="module")
def canvas():
    from conftest import _require_display

    _require_display()
    from vispy import app, scene

    app.use_app("pyqt6")
    c = scene.SceneCanvas(size=(24, 24), show=True, bgcolor=(0, 0, 0, 0), keys=None)
    yield c
    c.close()


def _levels(shape, n, n_ids):
    """``n`` valid coarse levels (two slots, ids 1 and ``n_ids``, half weight each)."""
    out = []
    for lv in range(1, n + 1):
        f = 2**lv
        cshape = tuple(-(-s // f) for s in shape)
        ids = np.broadcast_to(np.array([1, n_ids], np.int32), cshape + (2,)).copy()
        wts = np.full(cshape + (2,), 127, np.uint8)
        out.append((ids, wts, f))
    return out


@pytest.mark.gl
@pytest.mark.slow
def test_every_variant_compiles_and_links(canvas):
    """Draw each variant for real; a GLSL compile or link error raises out of the draw."""
    from vispy.visuals.transforms import STTransform

    from napari_volume_puzzle.render import LabelVolume

    shape = (8, 8, 8)
    # empty blocks compile skipping in; a 1-voxel checkerboard of two ids
    # makes every block mixed and visible, which compiles it out
    uniform = np.ones(shape, np.int32)
    uniform[:, :, :4] = 0
    checker = (np.indices(shape).sum(axis=0) % 2 + 1).astype(np.int32)
    colors = np.array([[0, 0, 0, 0], [1, 0, 0, 0.5], [0, 1, 0, 0.5]], float)
    done = []
    for mode, n, skip in VARIANTS:
        for child in list(canvas.scene.children):
            child.parent = None
        index = uniform if skip else checker
        levels = _levels(shape, n, int(index.max()))
        # level n: the draw compiles in the loops of levels 0..n (a view compiles in
        # only the levels it can select, see test_render_visual's culling tests)
        vis = LabelVolume(index, colors, levels, mode=mode, max_gpu_levels=MAX_LEVELS, level=n)
        vis.transform = STTransform(scale=(2.0, 2.0, 0.2), translate=(4.0, 4.0, -0.75))
        vis.parent = canvas.scene
        assert vis._shader_key[:3] == (mode, n, skip)  # the data really selected this variant
        img = canvas.render()  # compiles + links; vispy raises RuntimeError on a GL error
        frag = vis._program.shaders[1].code  # the source GL just compiled
        assert frag.count("= level_end(") == n + 1
        # the program also ran: the volume is drawn over black (coarse levels blend the
        # checker's two colours, so no channel reaches full red or green)
        assert img[..., :3].max() > 50
        if n in (0, MAX_LEVELS):  # with boundary shading and outlines too
            vis.shading, vis.outline = "boundary", True
            assert vis._shader_key[3:5] == (mode == "translucent", True)
            img = canvas.render()
            assert vis._program.shaders[1].code.count("boundary_factor(") >= 2
            assert img[..., :3].max() > 50
        done.append((mode, n, skip))
    assert done == VARIANTS


@pytest.mark.parametrize(("mode", "n", "skip"), VARIANTS)
def test_boundary_factor_is_compiled_in_only_where_used(mode, n, skip):
    """Translucent: the per-sample boundary factor (six id fetches) only with shading or outline."""
    calls = {}
    for shading, outline in [(False, False), (True, False), (False, True)]:
        code = re.sub(r"//[^\n]*", "", _fragment_source(mode, n, skip, MAX_LEVELS, shading=shading, outline=outline))
        calls[shading, outline] = code.count("boundary_factor(p, ")
        # with per-sample shading, visible samples leave the level-0 runs
        guard = "m = smp.a > 0.0 ? 1.0 : m;"
        assert (guard in code) == (mode == "translucent" and skip and (shading or outline))
    if mode == "translucent":
        assert calls == {(False, False): 0, (True, False): n + 1, (False, True): n + 1}
    else:
        assert set(calls.values()) == {0}  # first hit shades once, after the loops
