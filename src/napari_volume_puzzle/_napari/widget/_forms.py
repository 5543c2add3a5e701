"""magicgui forms of the widget, built from the parameters' one definition.

:class:`AutoParamsForm` is the automatic tab's parameter form: one magicgui widget per
field of :class:`~napari_volume_puzzle.auto.params.AutoParams`, with its choices and
bounds taken from the constants the numerics check against (``METHODS``,
``GRID_SIZE_RANGE``, ``BANDWIDTH_RULES``, ``INTERPOLATIONS``), so the form cannot offer a
value the pipeline refuses.
"""

from __future__ import annotations

from typing import Any

from magicgui import widgets as mw

__all__ = ["BANDWIDTH_VALUE", "AutoParamsForm"]

#: the bandwidth choice that enables the explicit value
BANDWIDTH_VALUE = "value"


class AutoParamsForm:
    """The automatic transfer function's parameters as a magicgui :class:`~magicgui.widgets.Container`.

    Attributes
    ----------
    container : magicgui.widgets.Container
        The form (``container.native`` is the Qt widget to place).
    method, grid_size, bandwidth, bandwidth_value, persistence, interpolation, seed
        The magicgui widgets of the fields (``.native`` is the Qt widget).
    """

    def __init__(self) -> None:
        from ...auto.density import BANDWIDTH_RULES, GRID_SIZE_RANGE
        from ...auto.params import INTERPOLATIONS, AutoParams
        from ...auto.projection import METHODS

        d = AutoParams()
        self.method = mw.ComboBox(label="Projection", choices=list(METHODS), value=d.method)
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
        self.container = mw.Container(
            widgets=[
                self.method,
                self.grid_size,
                self.bandwidth,
                self.bandwidth_value,
                self.persistence,
                self.interpolation,
                self.seed,
            ],
            labels=True,
        )
        self.container.margins = (0, 0, 0, 0)
        self.bandwidth.changed.connect(self._on_bandwidth_rule)

    def _on_bandwidth_rule(self, rule: Any) -> None:
        self.bandwidth_value.enabled = rule == BANDWIDTH_VALUE

    @property
    def widgets(self) -> list[mw.Widget]:
        return list(self.container)

    def params(self, **extra: Any) -> Any:
        """The form's values as an :class:`~napari_volume_puzzle.auto.params.AutoParams`
        (``extra`` sets fields the form does not show)."""
        from ...auto.params import AutoParams

        rule = self.bandwidth.value
        return AutoParams(
            method=self.method.value,
            grid_size=int(self.grid_size.value),
            bandwidth=float(self.bandwidth_value.value) if rule == BANDWIDTH_VALUE else rule,
            persistence=float(self.persistence.value),
            interpolation=self.interpolation.value,
            seed=int(self.seed.value),
            **extra,
        )

    def set_params(self, p: Any) -> None:
        """Show the fields of ``p`` (an AutoParams) without emitting change signals."""
        natives = [w.native for w in self.widgets]
        for n in natives:
            n.blockSignals(True)
        try:
            if p.method in self.method.choices:
                self.method.value = p.method
            self.grid_size.value = p.grid_size
            if isinstance(p.bandwidth, str):
                self.bandwidth.value = p.bandwidth
            else:
                bw = p.bandwidth if isinstance(p.bandwidth, float) else p.bandwidth[0]
                self.bandwidth.value = BANDWIDTH_VALUE
                self.bandwidth_value.value = float(bw)
            self.bandwidth_value.enabled = self.bandwidth.value == BANDWIDTH_VALUE
            self.persistence.value = p.persistence
            self.interpolation.value = p.interpolation
            self.seed.value = p.seed
        finally:
            for n in natives:
                n.blockSignals(False)
