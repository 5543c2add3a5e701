"""magicgui forms of the widget, built from the parameters' one definition.

:class:`AutoParamsForm` is the automatic tab's parameter form: one magicgui widget per
field of :class:`~napari_volume_puzzle.auto.params.AutoParams` that the tab shows, with
its choices and bounds taken from the constants the numerics check against (``METHODS``,
``GRID_SIZE_RANGE``, ``BANDWIDTH_RULES``, ``INTERPOLATIONS``, ``TRANSFORMS``,
``SCALINGS``), so the form cannot offer a value the pipeline refuses; the perplexity and
neighbours fields are enabled for the methods that take them (the projection's ``PARAMETERS``).

Fields the form does not show (``nan_policy``, ``categorical``, projection
parameters other than perplexity and n_neighbors) keep the values of the last
:meth:`AutoParamsForm.set_params` (a loaded result's), else the defaults.
"""

from __future__ import annotations

from typing import Any

from magicgui import widgets as mw

__all__ = ["AXES", "BANDWIDTH_VALUE", "SCRIPT_FIELDS", "AutoParamsForm", "projection_methods"]

#: the bandwidth choice that enables the explicit value
BANDWIDTH_VALUE = "value"
#: the method that takes two attributes as the density's axes (run from the 2D tab)
AXES = "axes"


def projection_methods() -> tuple[str, ...]:
    """The methods the automatic tab offers: every method of AutoParams but "axes"."""
    from ...auto.params import METHODS

    return tuple(m for m in METHODS if m != AXES)


#: the form's fields a script sets by parameter name on the dock widget itself
#: (``widget.grid_size.value = 64``); each is the magicgui widget of that AutoParams field
SCRIPT_FIELDS: tuple[str, ...] = (
    "method",
    "perplexity",
    "n_neighbors",
    "grid_size",
    "bandwidth",
    "persistence",
    "interpolation",
    "seed",
)

#: the value of the perplexity / n_neighbors spin boxes that means "not passed" (shown "auto")
_AUTO_PERPLEXITY = 1.0
_AUTO_NEIGHBORS = 1


def _takes(method: str, parameter: str) -> bool:
    """Whether projection ``method`` takes ``parameter`` (``"perplexity"``: t-SNE,
    ``"n_neighbors"``: the UMAPs)."""
    from ...auto.projection import PARAMETERS

    return parameter in PARAMETERS.get(method, ())


def _scaling_label(s: str | None) -> str:
    return "none" if s is None else str(s)


class AutoParamsForm:
    """The automatic transfer function's parameters as a magicgui :class:`~magicgui.widgets.Container`.

    Attributes
    ----------
    container : magicgui.widgets.Container
        The form (``container.native`` is the Qt widget to place).
    method, perplexity, n_neighbors, grid_size, bandwidth, bandwidth_value, persistence, interpolation, seed
        The magicgui widgets of the run's fields (``.native`` is the Qt widget).
        ``perplexity`` (t-SNE) and ``n_neighbors`` (UMAP) show "auto" at their minimum:
        not passed, so that the projection's default (adapted to small tables) applies;
        each is enabled only for the method it applies to.
    transform, standardize, exclude_positions, duplicate_threshold, keep_duplicates
        The attribute preparation's global controls (``keep_duplicates`` checked means
        ``duplicate_threshold=None``).
    transforms, scalings : dict
        Per-attribute transform and scaling overrides (``AutoParams.transforms`` and
        ``AutoParams.scalings``); the widget's preparation table edits them.
    """

    def __init__(self) -> None:
        from ...auto.density import BANDWIDTH_RULES, GRID_SIZE_RANGE
        from ...auto.params import INTERPOLATIONS, AutoParams
        from ...data.prepare import DUPLICATE_THRESHOLD, SCALINGS, TRANSFORMS

        d = AutoParams()
        self._base = d
        self.transforms: dict[str, str] = dict(d.transforms)
        self.scalings: dict[str, str | None] = dict(d.scalings)
        self.method = mw.ComboBox(label="Projection", choices=list(projection_methods()), value=d.method)
        self.perplexity = mw.FloatSpinBox(
            label="Perplexity (t-SNE)", min=_AUTO_PERPLEXITY, max=10_000.0, step=1.0, value=_AUTO_PERPLEXITY
        )
        self.perplexity.native.setDecimals(2)
        self.perplexity.native.setSpecialValueText("auto")
        self.perplexity.tooltip = "auto: 30, or (rows - 2) / 3 on small tables"
        # a float spin box shown without decimals: magicgui's int spin box (superqt's) has no
        # special value text
        self.n_neighbors = mw.FloatSpinBox(
            label="Neighbours (UMAP)", min=_AUTO_NEIGHBORS, max=10_000, step=1, value=_AUTO_NEIGHBORS
        )
        self.n_neighbors.native.setDecimals(0)
        self.n_neighbors.native.setSpecialValueText("auto")
        self.n_neighbors.tooltip = "auto: 15, or rows - 1 on small tables"
        self.grid_size = mw.SpinBox(
            label="Grid size", min=GRID_SIZE_RANGE[0], max=GRID_SIZE_RANGE[1], value=d.grid_size
        )
        self.bandwidth = mw.ComboBox(label="Bandwidth", choices=[*BANDWIDTH_RULES, BANDWIDTH_VALUE], value=d.bandwidth)
        self.bandwidth_value = mw.FloatSpinBox(label="Bandwidth value", min=1e-4, max=1e6, step=0.05, value=0.5)
        self.bandwidth_value.native.setDecimals(4)
        self.bandwidth_value.enabled = False
        self.persistence = mw.FloatSpinBox(label="Persistence", min=0.0, max=1.0, step=0.01, value=d.persistence)
        self.persistence.native.setDecimals(3)
        self.interpolation = mw.ComboBox(label="Interpolation", choices=list(INTERPOLATIONS), value=d.interpolation)
        self.seed = mw.SpinBox(label="Seed", min=0, max=2**31 - 1, value=d.seed)
        # the attribute preparation
        self.transform = mw.ComboBox(label="Transform", choices=list(TRANSFORMS), value=d.transform)
        self.transform.tooltip = "of every numeric attribute (auto: log/asinh of heavy tails); per attribute below"
        self.standardize = mw.ComboBox(
            label="Scaling", choices=[(_scaling_label(s), s) for s in SCALINGS], value=d.standardize
        )
        self.standardize.tooltip = "auto: z-score, robust where outliers dominate an attribute's spread"
        self.exclude_positions = mw.CheckBox(label="Leave out positions", value=bool(d.exclude_positions))
        self.exclude_positions.tooltip = "attributes named like positions (centroid, bbox, x, ...) are not projected"
        self.duplicate_threshold = mw.FloatSpinBox(
            label="Near-duplicate |r| above",
            min=0.01,
            max=1.0,
            step=0.01,
            value=DUPLICATE_THRESHOLD if d.duplicate_threshold is None else d.duplicate_threshold,
        )
        self.duplicate_threshold.native.setDecimals(3)
        self.duplicate_threshold.tooltip = "an attribute this correlated with an earlier one is left out"
        self.keep_duplicates = mw.CheckBox(label="Keep near-duplicates", value=d.duplicate_threshold is None)
        self.container = mw.Container(
            widgets=[
                self.method,
                self.perplexity,
                self.n_neighbors,
                self.grid_size,
                self.bandwidth,
                self.bandwidth_value,
                self.persistence,
                self.interpolation,
                self.seed,
                self.transform,
                self.standardize,
                self.exclude_positions,
                self.duplicate_threshold,
                self.keep_duplicates,
            ],
            labels=True,
        )
        self.container.margins = (0, 0, 0, 0)
        self.bandwidth.changed.connect(self._on_bandwidth_rule)
        self.method.changed.connect(self._on_method)
        self.keep_duplicates.changed.connect(self._on_keep_duplicates)
        self._on_method(self.method.value)
        self._on_keep_duplicates(self.keep_duplicates.value)

    def _on_bandwidth_rule(self, rule: Any) -> None:
        self.bandwidth_value.enabled = rule == BANDWIDTH_VALUE

    def _on_method(self, method: Any) -> None:
        self.perplexity.enabled = _takes(method, "perplexity")
        self.n_neighbors.enabled = _takes(method, "n_neighbors")

    def _on_keep_duplicates(self, keep: Any) -> None:
        self.duplicate_threshold.enabled = not keep

    @property
    def widgets(self) -> list[mw.Widget]:
        return list(self.container)

    @property
    def preparation_widgets(self) -> list[mw.bases.ValueWidget]:
        """The widgets whose values change the attribute preparation."""
        return [
            self.transform,
            self.standardize,
            self.exclude_positions,
            self.duplicate_threshold,
            self.keep_duplicates,
        ]

    def set_transform(self, name: str, kind: str) -> None:
        """Override the transform of attribute ``name``; the global transform removes the override."""
        if kind == self.transform.value:
            self.transforms.pop(name, None)
        else:
            self.transforms[name] = kind

    def transform_choice(self, name: str) -> str:
        """The transform asked for attribute ``name``: its override, else the global one."""
        return self.transforms.get(name, self.transform.value)

    def set_scaling(self, name: str, kind: str | None) -> None:
        """Override the scaling of attribute ``name``; the global scaling removes the override."""
        if kind == self.standardize.value:
            self.scalings.pop(name, None)
        else:
            self.scalings[name] = kind

    def scaling_choice(self, name: str) -> str | None:
        """The scaling asked for attribute ``name``: its override, else the global one."""
        return self.scalings.get(name, self.standardize.value)

    def _projection_params(self, method: str) -> dict[str, Any]:
        base = self._base
        pp = {k: v for k, v in base.projection_params.items() if k not in ("perplexity", "n_neighbors")}
        if base.method != method:
            pp = {}  # another method's extra parameters do not apply
        if _takes(method, "perplexity") and float(self.perplexity.value) > _AUTO_PERPLEXITY:
            pp["perplexity"] = float(self.perplexity.value)
        if _takes(method, "n_neighbors") and round(self.n_neighbors.value) > _AUTO_NEIGHBORS:
            pp["n_neighbors"] = int(round(self.n_neighbors.value))
        return pp

    def params(self, **extra: Any) -> Any:
        """The form's values as an :class:`~napari_volume_puzzle.auto.params.AutoParams`
        (``extra`` sets fields the form does not show)."""
        base = self._base
        rule = self.bandwidth.value
        method = self.method.value
        exclude: Any = bool(self.exclude_positions.value)
        if exclude and not isinstance(base.exclude_positions, bool):
            exclude = base.exclude_positions  # an explicit list of positions, as loaded
        fields: dict[str, Any] = {
            "method": method,
            "grid_size": int(self.grid_size.value),
            "bandwidth": float(self.bandwidth_value.value) if rule == BANDWIDTH_VALUE else rule,
            "persistence": float(self.persistence.value),
            "interpolation": self.interpolation.value,
            "seed": int(self.seed.value),
            "transform": self.transform.value,
            "transforms": dict(self.transforms),
            "standardize": self.standardize.value,
            "scalings": dict(self.scalings),
            "exclude_positions": exclude,
            "duplicate_threshold": None if self.keep_duplicates.value else float(self.duplicate_threshold.value),
            "projection_params": self._projection_params(method),
        }
        fields.update(extra)
        return base.replace(**fields)

    def set_params(self, p: Any) -> None:
        """Show the fields of ``p`` (an AutoParams) without emitting change signals.

        A method the form does not offer (``"axes"``) leaves the projection choice as it is.
        """
        natives = [w.native for w in self.widgets]
        for n in natives:
            n.blockSignals(True)
        try:
            self._base = p
            if p.method in self.method.choices:
                self.method.value = p.method
            pp = p.projection_params
            self.perplexity.value = (
                float(pp.get("perplexity", _AUTO_PERPLEXITY)) if _takes(p.method, "perplexity") else _AUTO_PERPLEXITY
            )
            self.n_neighbors.value = (
                float(pp.get("n_neighbors", _AUTO_NEIGHBORS)) if _takes(p.method, "n_neighbors") else _AUTO_NEIGHBORS
            )
            self.grid_size.value = p.grid_size
            if isinstance(p.bandwidth, str):
                self.bandwidth.value = p.bandwidth
            else:
                bw = p.bandwidth if isinstance(p.bandwidth, float) else p.bandwidth[0]
                self.bandwidth.value = BANDWIDTH_VALUE
                self.bandwidth_value.value = float(bw)
            self.persistence.value = p.persistence
            self.interpolation.value = p.interpolation
            self.seed.value = p.seed
            self.transform.value = p.transform
            self.transforms = dict(p.transforms)
            self.standardize.value = p.standardize
            self.scalings = dict(p.scalings)
            self.exclude_positions.value = bool(p.exclude_positions)
            self.keep_duplicates.value = p.duplicate_threshold is None
            if p.duplicate_threshold is not None:
                self.duplicate_threshold.value = float(p.duplicate_threshold)
        finally:
            for n in natives:
                n.blockSignals(False)
        self._on_bandwidth_rule(self.bandwidth.value)
        self._on_method(self.method.value)
        self._on_keep_duplicates(self.keep_duplicates.value)
