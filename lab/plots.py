"""Figures shared by the inspection commands: 2-D projections of embeddings (UMAP,
t-SNE or PCA, whichever is installed) and saving a matplotlib figure."""

from __future__ import annotations

import pathlib
from collections.abc import Callable

import numpy as np

# ``(x [M, D], seed) -> (points [M, 2], the projection's name)``.
ProjectFn = Callable[[np.ndarray, int], tuple[np.ndarray, str]]


def pca_2d(x: np.ndarray) -> np.ndarray:
    """Projection of ``x [M, D]`` onto its first two principal axes, [M, 2] (numpy SVD)."""
    x = np.asarray(x, np.float64)
    centred = x - x.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    proj = centred @ vt[:2].T
    # Fewer than 2 feature dims or samples: pad so the scatter still has an axis.
    return np.pad(proj, ((0, 0), (0, 2 - proj.shape[1])))


def _umap_2d(x: np.ndarray, seed: int) -> np.ndarray | None:
    try:
        import umap
    except ImportError:
        return None
    reducer = umap.UMAP(n_components=2, n_neighbors=min(15, len(x) - 1), random_state=seed)
    return np.asarray(reducer.fit_transform(np.asarray(x, np.float64)))


def project_2d(x: np.ndarray, seed: int, umap_first: bool = False) -> tuple[np.ndarray, str]:
    """A 2-D projection of ``x [M, D]`` and its name (for the title).

    UMAP (umap-learn, DisDP Fig. 5's choice) when ``umap_first`` and it is
    importable, else t-SNE (scikit-learn) when importable, else PCA; too few
    points (< 8) for a neighbour graph always give PCA.
    """
    wanted = "UMAP or t-SNE" if umap_first else "t-SNE"
    if len(x) < 8:
        return pca_2d(x), f"PCA (too few frames for {wanted})"
    if umap_first:
        points = _umap_2d(x, seed)
        if points is not None:
            return points, "UMAP"
    try:
        from sklearn.manifold import TSNE
    except ImportError:
        missing = "neither umap-learn nor scikit-learn" if umap_first else "scikit-learn not"
        return pca_2d(x), f"PCA ({missing} installed, so no {wanted})"
    tsne = TSNE(n_components=2, perplexity=min(30.0, (len(x) - 1) / 3), random_state=seed)
    name = "t-SNE (umap-learn not installed)" if umap_first else "t-SNE"
    return tsne.fit_transform(np.asarray(x, np.float64)), name


def save_figure(fig, plt, path: pathlib.Path) -> pathlib.Path:
    """Writes ``fig`` to ``path`` (parents made, 100 dpi) and closes it; returns ``path``."""
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
