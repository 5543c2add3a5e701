"""The automatic transfer function (paper section 3.2), one module per stage, in order.

``attributes -> projection (n, 2) -> Gaussian KDE on a G x G grid -> Morse-Smale complex
-> geodesic interpolation (RK4 streamlines) -> sigma = d_v / (d_p + d_v) -> RGBA``

* :mod:`.projection`: PCA, UMAP and t-SNE (our numba UMAP and t-SNE in ``_umap`` and
  ``_tsne``; umap-learn on request);
* :mod:`.density`: binned FFT Gaussian kernel density on a grid, bandwidth rules;
* :mod:`.morse`: Morse-Smale complex of the density, persistence simplification;
* :mod:`.geodesic`: RK4 gradient streamlines, arc lengths to peak and valley, sigma;
* :mod:`.params`: :class:`AutoParams`, the frozen parameters of a run;
* :mod:`.pipeline`: :func:`auto_transfer_function` and its :class:`AutoResult`;
* :mod:`.patterns`: :func:`find_patterns`, the attribute subsets whose transfer function
  organises space the most, scored by :func:`spatial_coherence`.

Numba kernels live in the ``_<stage>_kernels`` modules beside each stage and are imported
lazily, so this package imports without compiling anything.
"""

import lazy_loader as _lazy

__getattr__, __dir__, __all__ = _lazy.attach_stub(__name__, __file__)
