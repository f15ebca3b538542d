"""Ink images of prepared letters: anti-aliased rasters, directional feature maps, the path.

Every function works on many letters at once. A letter's strokes (S, 100, 2) are first put in
its *box frame*: centred on the bounding box, divided by half its longer side, so the letter
spans [-1, 1] on its longer axis and keeps its aspect ratio (the box frame removes size and
position, as the normalized frame does, but is independent of where the mean point falls).

Splatting (no per-point Python loop). Each pen-down segment p_j -> p_{j+1} of length l_j is cut
into K pieces; piece k is a point q = p_j + (k + 1/2)/K (p_{j+1} - p_j) of mass m = l_j / K. In
pixel coordinates u = m0 + (x + 1)/2 (G - 1 - 2 m0) (m0 = margin) a point adds its mass to the
four pixels around it with bilinear weights (1 - fu)(1 - fv), fu (1 - fv), ... One
`np.bincount` over (letter, channel, row, column) indices does every letter in a chunk.

Channels. With theta_j the direction of segment j and a = theta_j / (2 pi / D), the mass of a
piece goes to direction channels floor(a) mod D and floor(a) + 1 mod D with weights
1 - frac(a) and frac(a) (the classic online-handwriting directional feature, D = 8 pen
directions; D = 4 *orientations* fold theta mod pi). The ink raster is the sum over channels.

Maps are blurred with a Gaussian of sigma pixels (pen width relative to the letter, since the
box frame fixes letter size) and pooled by block means to a coarse P x P grid, both at once as
A M A^T with a (P, G) matrix A (`blur_pool_matrix`); then divided by the total ink mass (so a
letter's maps are a distribution over cells and channels) and square-rooted (the usual
variance-stabilizing power for directional histograms). Cost is linear in the number of points:
about 0.1 ms per letter for one set of maps on one core.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from quill.preprocessing import Prepared, stroke_points

__all__ = [
    "Ink",
    "stack",
    "from_points",
    "stroke_summary",
    "blur_pool_matrix",
    "splat",
    "ink_maps",
    "arc_path",
]

_EPS = 1e-9


@dataclass(frozen=True)
class Ink:
    """All strokes of many letters, stacked: letter i owns strokes owner == i."""

    points: np.ndarray  # (T, N, 2) box frame, T strokes of N points
    owner: np.ndarray  # (T,) letter index of each stroke, non-decreasing
    n_letters: int
    aspect: np.ndarray  # (n,) log(height / width) of the bounding box
    n_strokes: np.ndarray  # (n,) strokes per letter


def stack(items: Sequence[Prepared]) -> Ink:
    """Strokes of `items` in their box frames (see the module docstring)."""
    counts = np.array([p.n_strokes for p in items], dtype=np.int64)
    if not len(items):
        return from_points(np.zeros((0, 2, 2)), counts)
    return from_points(stroke_points(np.concatenate([p.strokes for p in items])), counts)


def from_points(points: np.ndarray, counts: np.ndarray) -> Ink:
    """Letters whose strokes are `points` (T, N, 2), `counts[i]` consecutive strokes each."""
    n = len(counts)
    owner = np.repeat(np.arange(n), counts)
    if n == 0:
        return Ink(points, owner, 0, np.zeros(0), counts)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
    lo = np.minimum.reduceat(points.min(axis=1), starts, axis=0)
    hi = np.maximum.reduceat(points.max(axis=1), starts, axis=0)
    size = hi - lo
    half = np.maximum(size.max(axis=1), _EPS) / 2
    box = (points - ((lo + hi) / 2)[owner, None, :]) / half[owner, None, None]
    aspect = np.log((size[:, 1] + 1e-3 * half) / (size[:, 0] + 1e-3 * half))
    return Ink(box, owner, n, aspect, counts)


def stroke_summary(ink: Ink, n_strokes: int = 3) -> np.ndarray:
    """(n, 1 + 5 n_strokes): log stroke count, then per stroke (first `n_strokes`, zero-padded)
    its centroid (x, y), half-extent (x, y) in the box frame and share of the letter's ink.

    This is what tells a dotted i from an l, or a crossed t from an l: small strokes carry
    little ink, so the ink maps alone barely see them.
    """
    pts = ink.points
    length = np.hypot(*np.moveaxis(np.diff(pts, axis=1), -1, 0)).sum(axis=1)  # (T,)
    total = np.bincount(ink.owner, length, minlength=ink.n_letters)
    starts = np.searchsorted(ink.owner, np.arange(ink.n_letters))
    rank = np.arange(len(pts)) - starts[ink.owner]  # stroke index within its letter
    keep = rank < n_strokes
    rows = np.column_stack(
        [
            pts.mean(axis=1),
            (pts.max(axis=1) - pts.min(axis=1)) / 2,
            length / np.maximum(total[ink.owner], _EPS),
        ]
    )
    out = np.zeros((ink.n_letters, n_strokes, 5))
    out[ink.owner[keep], rank[keep]] = rows[keep]
    return np.column_stack([np.log(ink.n_strokes), out.reshape(ink.n_letters, 5 * n_strokes)])


def blur_pool_matrix(grid: int, pool: int, sigma: float) -> np.ndarray:
    """(pool, grid) A with A[p, g] = mean over pixels h of block p of N(h - g; 0, sigma^2).

    A M A^T is M blurred by a Gaussian of `sigma` pixels (zero outside the grid) and then
    block-averaged to pool x pool; separable, so it is two small matrix products.
    """
    h = np.arange(grid)
    if sigma > 0:
        k = np.exp(-0.5 * ((h[:, None] - h[None, :]) / sigma) ** 2)
        k /= k.sum(axis=0, keepdims=True).max()  # same kernel weight everywhere inside
    else:
        k = np.eye(grid)
    b = grid // pool
    return k.reshape(pool, b, grid).mean(axis=1)


def splat(
    ink: Ink,
    grid: int = 32,
    directions: int = 8,
    oriented: bool = True,
    pieces: int = 2,
    margin: float = 2.0,
    letters: slice | None = None,
) -> np.ndarray:
    """(m, directions, grid, grid) raw ink mass per direction channel and pixel.

    `letters` restricts to a contiguous range of letters (chunking bounds memory).
    `oriented=False` folds opposite directions (theta mod pi); `directions=1` is the raster.
    """
    sl = letters or slice(0, ink.n_letters)
    lo, hi = sl.start, sl.stop
    take = (ink.owner >= lo) & (ink.owner < hi)
    pts, own = ink.points[take], ink.owner[take] - lo
    m, g, d = hi - lo, grid, directions
    p0, seg = pts[:, :-1], np.diff(pts, axis=1)  # (T, N-1, 2)
    length = np.hypot(seg[..., 0], seg[..., 1])
    period = 2 * np.pi if oriented else np.pi
    a = np.mod(np.arctan2(seg[..., 1], seg[..., 0]), period) / (period / d)
    c0 = np.floor(a).astype(np.int64)
    fa = (a - c0)[..., None]
    c0 = (c0 % d)[..., None]
    f = (np.arange(pieces) + 0.5) / pieces
    q = p0[:, :, None, :] + f[:, None] * seg[:, :, None, :]  # (T, N-1, K, 2)
    uv = margin + (q + 1) / 2 * (g - 1 - 2 * margin)
    u, v = uv[..., 0], (g - 1) - uv[..., 1]  # column from x, row from y (y up)
    iu, iv = np.floor(u).astype(np.int64), np.floor(v).astype(np.int64)
    fu, fv = u - iu, v - iv
    mass = (length / pieces)[..., None]
    base = own[:, None, None] * d
    idx, w = [], []
    for di, dj, w_pix in (
        (0, 0, (1 - fu) * (1 - fv)),
        (0, 1, fu * (1 - fv)),
        (1, 0, (1 - fu) * fv),
        (1, 1, fu * fv),
    ):
        pix = np.clip(iv + di, 0, g - 1) * g + np.clip(iu + dj, 0, g - 1)
        for dc, w_dir in ((0, 1 - fa), (1, fa)):
            idx.append(((base + (c0 + dc) % d) * (g * g) + pix).ravel())
            w.append((mass * w_pix * w_dir).ravel())
    out = np.bincount(np.concatenate(idx), np.concatenate(w), minlength=m * d * g * g)
    return out.reshape(m, d, g, g)


def ink_maps(
    ink: Ink,
    grid: int = 32,
    directions: int = 8,
    oriented: bool = True,
    sigma: float = 1.5,
    pool: int = 8,
    pieces: int = 2,
    margin: float = 2.0,
    chunk: int = 256,
) -> np.ndarray:
    """(n, directions, pool, pool): splatted, blurred, pooled, mass-normalized, square-rooted.

    `grid` must be a multiple of `pool`. Letters are done `chunk` at a time.
    """
    a = blur_pool_matrix(grid, pool, sigma)
    out = np.empty((ink.n_letters, directions, pool, pool))
    for lo in range(0, ink.n_letters, chunk):
        sl = slice(lo, min(lo + chunk, ink.n_letters))
        raw = splat(ink, grid, directions, oriented, pieces, margin, sl)
        out[sl] = np.einsum("pg,mdgh,qh->mdpq", a, raw, a, optimize=True)
    total = out.sum(axis=(1, 2, 3), keepdims=True)
    return np.sqrt(np.maximum(out, 0) / np.maximum(total, _EPS))


def arc_path(ink: Ink, n_points: int = 32) -> np.ndarray:
    """(n, 2 n_points) the pen-down path of each letter resampled uniformly by arc length.

    Strokes are concatenated in writing order (pen-up jumps add no length); point k sits at
    arc length k / (n_points - 1) of the total, linearly interpolated between the two path
    points around it. x-block then y-block, in the box frame.
    """
    n, pts = ink.n_letters, ink.points
    if n == 0:
        return np.zeros((0, 2 * n_points))
    n_pts = pts.shape[1]
    seg = np.hypot(*np.moveaxis(np.diff(pts, axis=1), -1, 0))  # (T, N-1)
    seg = np.concatenate([np.zeros((len(pts), 1)), seg], axis=1).ravel()  # (T N,), 0 at pen-down
    flat = pts.reshape(-1, 2)
    letter = np.repeat(ink.owner, n_pts)
    first = np.searchsorted(letter, np.arange(n))  # first path point of each letter
    last = np.append(first[1:], len(letter)) - 1
    cum = np.cumsum(seg)
    total = cum[last] - cum[first]
    rel = (cum - cum[first][letter]) / np.maximum(total[letter], _EPS)  # [0, 1] per letter
    target = np.linspace(0.0, 1.0, n_points)
    # interval j with rel[j] <= target < rel[j + 1], searched on one rising key letter + rel/2
    key = letter + 0.5 * rel
    j = np.searchsorted(key, (np.arange(n)[:, None] + 0.5 * target).ravel(), side="right") - 1
    j = np.clip(j, np.repeat(first, n_points), np.repeat(last - 1, n_points))
    if n_pts == 1:
        return np.tile(flat[first], (1, n_points)).reshape(n, 2, n_points).reshape(n, -1)
    t = np.tile(target, n)
    frac = np.clip((t - rel[j]) / np.maximum(rel[j + 1] - rel[j], _EPS), 0.0, 1.0)
    xy = flat[j] + frac[:, None] * (flat[j + 1] - flat[j])
    return xy.reshape(n, n_points, 2).transpose(0, 2, 1).reshape(n, -1)
