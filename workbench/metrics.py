"""Errors against ground truth."""

from __future__ import annotations

import numpy as np

from .errors import WorkbenchError

__all__ = ["correspondence_errors", "errors_by_label", "cumulative_curve", "flipped_triangles", "left_right_swaps",
           "label_agreement", "weight_errors"]


def correspondence_errors(X: np.ndarray, truth: np.ndarray, height: float) -> dict:
    """Per-vertex distance of found positions ``X : (n, 3)`` to ``truth : (n, 3)``, in % of `height`.

    Returns
    -------
    dict
        ``mean``, ``p95``, ``max`` (percent of height) and ``per_vertex : (n,) float64``.
    """
    X, truth = np.asarray(X, dtype=np.float64), np.asarray(truth, dtype=np.float64)
    if X.shape != truth.shape:
        raise WorkbenchError(f"correspondence_errors: X {X.shape} and truth {truth.shape} differ")
    if not height > 0:
        raise WorkbenchError(f"correspondence_errors: height must be positive, got {height}")
    e = 100.0 * np.linalg.norm(X - truth, axis=1) / height
    return {"mean": float(e.mean()), "p95": float(np.percentile(e, 95)), "max": float(e.max()), "per_vertex": e}


def errors_by_label(errors: np.ndarray, labels: np.ndarray) -> dict:
    """Per-vertex errors summarised per label (e.g. the body part of each source vertex).

    Parameters
    ----------
    errors : (n,) float64
        Per-vertex errors (``correspondence_errors(...)["per_vertex"]``).
    labels : (n,) int
        A non-negative label per vertex.

    Returns
    -------
    dict
        ``label -> {"vertices": int, "mean": float, "p95": float, "sum": float}`` for
        every label that occurs, in increasing order; ``sum`` is the labels' share of
        the total in absolute terms, so that two methods' difference can be split by label.

    Examples
    --------
    >>> out = errors_by_label(np.array([1.0, 3.0, 10.0]), np.array([0, 0, 2]))
    >>> sorted(out), out[0]["mean"], out[2]["vertices"]
    ([0, 2], 2.0, 1)
    """
    e = np.asarray(errors, dtype=np.float64)
    lab = np.asarray(labels)
    if e.ndim != 1 or lab.shape != e.shape:
        raise WorkbenchError(f"errors_by_label: expected errors (n,) and labels (n,), got {e.shape} and {lab.shape}")
    if not np.issubdtype(lab.dtype, np.integer) or (len(lab) and lab.min() < 0):
        raise WorkbenchError("errors_by_label: labels must be non-negative integers")
    if not np.all(np.isfinite(e)):
        raise WorkbenchError("errors_by_label: errors must be finite")
    out = {}
    for k in np.unique(lab):
        ek = e[lab == k]
        out[int(k)] = {"vertices": int(len(ek)), "mean": float(ek.mean()), "p95": float(np.percentile(ek, 95)),
                       "sum": float(ek.sum())}
    return out


def cumulative_curve(errors: np.ndarray, thresholds: np.ndarray) -> np.ndarray:
    """% of vertices whose error is at or below each threshold (the Princeton correspondence protocol)."""
    errors = np.sort(np.asarray(errors, dtype=np.float64))
    return 100.0 * np.searchsorted(errors, np.asarray(thresholds), side="right") / len(errors)


def flipped_triangles(V_before: np.ndarray, V_after: np.ndarray, F: np.ndarray) -> int:
    """Triangles whose normal turned by more than 90 degrees between two embeddings of one topology."""
    def normals(V):
        t = V[F]
        return np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    return int(np.sum(np.einsum("ij,ij->i", normals(V_before), normals(V_after)) < 0))


def left_right_swaps(X: np.ndarray, truth: np.ndarray, lateral: np.ndarray) -> float:
    """% of lateral vertices that landed nearer the mirror image of their true position.

    Parameters
    ----------
    X, truth : (n, 3) float64
        Found and true positions on the target.
    lateral : (n,) float64
        Each source vertex's signed distance from the source's mid-sagittal plane
        (e.g. its x coordinate for a body facing +z).

    The target's own left-right axis is taken as the direction from the
    truth's right-side centroid to its left-side centroid; only vertices
    farther than 5 % of the width from the mid-plane count.
    """
    X, truth, lateral = (np.asarray(a, dtype=np.float64) for a in (X, truth, lateral))
    far = np.abs(lateral) > 0.05 * np.ptp(lateral)
    left, right = far & (lateral > 0), far & (lateral < 0)
    if not left.any() or not right.any():
        return 0.0
    axis = truth[left].mean(axis=0) - truth[right].mean(axis=0)
    axis /= np.linalg.norm(axis)
    centre = 0.5 * (truth[left].mean(axis=0) + truth[right].mean(axis=0))
    mirrored = truth - 2 * ((truth - centre) @ axis)[:, None] * axis
    d_true = np.linalg.norm(X - truth, axis=1)
    d_mirror = np.linalg.norm(X - mirrored, axis=1)
    return float(100.0 * np.mean(d_mirror[far] < d_true[far]))


def label_agreement(labels: np.ndarray, labels_at_images: np.ndarray, weights: np.ndarray) -> float:
    """% of the weight whose label is the same at its image (e.g. a body part under each vertex).

    Parameters
    ----------
    labels, labels_at_images : (n,) int or str
        A label per source vertex and the label of the target at that vertex's image.
    weights : (n,) float
        Non-negative, e.g. vertex areas; they need not sum to 1.

    Examples
    --------
    >>> label_agreement(np.array([0, 0, 1]), np.array([0, 1, 1]), np.array([1.0, 1.0, 2.0]))
    75.0
    """
    labels, at = np.asarray(labels), np.asarray(labels_at_images)
    w = np.asarray(weights, dtype=np.float64)
    if labels.shape != at.shape or labels.shape != w.shape or labels.ndim != 1:
        raise WorkbenchError(f"label_agreement: labels {labels.shape}, labels_at_images {at.shape} and "
                             f"weights {w.shape} must be the same (n,)")
    if not (np.all(np.isfinite(w)) and np.all(w >= 0) and w.sum() > 0):
        raise WorkbenchError("label_agreement: weights must be finite, non-negative and not all 0")
    return float(100.0 * w[labels == at].sum() / w.sum())


def weight_errors(W, T) -> dict:
    """Skin-weight errors against the truth.

    Parameters
    ----------
    W, T : (m, J) scipy.sparse matrix or array of float64
        Weights and true weights.

    Returns
    -------
    dict
        ``weight_l1`` (mean over vertices of ``sum_j |W_ij - T_ij|``, 0..2), ``weight_l1_max``,
        ``precision`` and ``recall`` of the influence sets (mean over vertices; a joint influences
        a vertex when its weight exceeds 1e-9: a blend can carry rounding-sized shares, 1e-15,
        of a neighbour's joints, which move nothing).

    Examples
    --------
    >>> import numpy as np
    >>> weight_errors(np.array([[1.0, 0], [0.5, 0.5]]), np.array([[1.0, 0], [1.0, 0]]))["weight_l1"]
    0.5
    """
    import scipy.sparse as sp

    W, T = sp.csr_matrix(W), sp.csr_matrix(T)
    if W.shape != T.shape:
        raise WorkbenchError(f"weight errors: shapes differ, {W.shape} vs {T.shape}")
    l1 = np.asarray(abs(W - T).sum(axis=1)).ravel()
    Wb, Tb = (W > 1e-9).astype(np.float64), (T > 1e-9).astype(np.float64)
    both = np.asarray(Wb.multiply(Tb).sum(axis=1)).ravel()
    nw, nt = np.asarray(Wb.sum(axis=1)).ravel(), np.asarray(Tb.sum(axis=1)).ravel()
    return {"weight_l1": float(l1.mean()), "weight_l1_max": float(l1.max()),
            "precision": float(np.mean(both / np.maximum(nw, 1))), "recall": float(np.mean(both / np.maximum(nt, 1)))}
