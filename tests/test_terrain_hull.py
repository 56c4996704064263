"""Swing-path terrain scan and the batched upper hull: scipy parity, bounds, exact breakpoints."""

from __future__ import annotations

import numpy as np
import torch
from scipy.spatial import ConvexHull

from torchref.terrain.heightfield import HeightField
from torchref.terrain.hull import scan_segment, segment_hull_at, upper_hull_at


def _scipy_upper_hull(s, h, z0, z1):
    """Upper hull vertices (sorted by s) of the points plus the two end points, by qhull."""
    pts = np.concatenate([[[0.0, z0]], np.stack([s, h], axis=1), [[1.0, z1]]])
    hull = ConvexHull(pts)
    v = pts[hull.vertices]
    v = v[np.argsort(v[:, 0])]
    # keep the chain from (0, z0) to (1, z1) that lies above the chord between them
    chord = z0 + (z1 - z0) * v[:, 0]
    upper = v[(v[:, 1] >= chord - 1e-12)]
    return upper


def _random_clouds(B, N, seed):
    g = torch.Generator().manual_seed(seed)
    s = torch.rand(B, N, generator=g, dtype=torch.float64)
    h = torch.randn(B, N, generator=g, dtype=torch.float64) * 0.3
    valid = torch.rand(B, N, generator=g) > 0.2
    z0 = torch.randn(B, generator=g, dtype=torch.float64) * 0.3
    z1 = torch.randn(B, generator=g, dtype=torch.float64) * 0.3
    sq = torch.rand(B, generator=g, dtype=torch.float64)
    return s, h, valid, z0, z1, sq


def test_hull_equals_scipy(device):
    B, N = 400, 30
    s, h, valid, z0, z1, sq = _random_clouds(B, N, seed=0)
    y, slope, res = upper_hull_at(*(t.to(device) for t in (s, h, valid, sq, z0, z1)), iters=8)
    want, want_slope = np.empty(B), np.empty(B)
    for i in range(B):
        m = valid[i].numpy()
        up = _scipy_upper_hull(s[i].numpy()[m], h[i].numpy()[m], z0[i].item(), z1[i].item())
        want[i] = np.interp(sq[i].item(), up[:, 0], up[:, 1])
        k = np.clip(np.searchsorted(up[:, 0], sq[i].item()) - 1, 0, len(up) - 2)
        want_slope[i] = (up[k + 1, 1] - up[k, 1]) / (up[k + 1, 0] - up[k, 0])
    np.testing.assert_allclose(y.cpu().numpy(), want, atol=1e-9, rtol=0)
    np.testing.assert_allclose(slope.cpu().numpy(), want_slope, atol=1e-6, rtol=0)
    assert res.max() <= 1e-9


def test_hull_never_below_samples_and_bound_holds_unconverged():
    B, N = 300, 25
    s, h, valid, z0, z1, _ = _random_clouds(B, N, seed=1)
    exact = []
    # evaluate at every sample's own parameter: the hull is >= the sample there
    for k in range(N):
        y, _, _ = upper_hull_at(s, h, valid, s[:, k], z0, z1, iters=8)
        # (1e-5: the sample sits at distance 0 from the query, scored through the 1e-8 floor,
        # which lowers the hull by <= |slope| * 1e-8; random clouds have slopes ~ 1e3)
        assert (y[valid[:, k]] >= h[valid[:, k], k] - 1e-5).all()
        exact.append(y)
    # one Newton step is not converged, but y + F/2 still bounds the hull from above
    for k in range(N):
        y1, _, res = upper_hull_at(s, h, valid, s[:, k], z0, z1, iters=1)
        assert (y1 >= exact[k] - 1e-6).all()
        assert (y1 - res <= exact[k] + 1e-6).all()  # the iterate itself is a lower bound
    # end points are hull vertices; the query is clamped to [1e-6, 1 - 1e-6], so H(0) reads
    # z0 + 1e-6 * slope
    y0, sl, _ = upper_hull_at(s, h, valid, torch.zeros(B, dtype=torch.float64), z0, z1, iters=8)
    torch.testing.assert_close(y0, z0 + 1e-6 * sl, atol=1e-7, rtol=0)


def _hf(seed=0):
    g = torch.Generator().manual_seed(seed)
    return HeightField.from_tensor(
        torch.rand(40, 50, generator=g, dtype=torch.float64) * 0.3, (0.3, -0.2), 0.05
    )


def _segments(hf, B, seed):
    g = torch.Generator().manual_seed(seed)
    x0, y0, x1, y1 = hf.bounds  # 2.45 m x 1.95 m: segments stay on the map
    mid = torch.tensor([0.5 * (x0 + x1), 0.5 * (y0 + y1)], dtype=torch.float64)
    p0 = mid + torch.rand(B, 2, generator=g, dtype=torch.float64) * 0.4 - 0.2
    ang = torch.rand(B, generator=g, dtype=torch.float64) * 2 * np.pi
    L = torch.rand(B, generator=g, dtype=torch.float64) * 0.7
    return p0, p0 + torch.stack([L * ang.cos(), L * ang.sin()], -1)


def test_scan_finds_every_breakpoint(device):
    hf = _hf().to(device)
    p0, p1 = (p.to(device) for p in _segments(hf, 500, seed=3))
    s, h, valid = scan_segment(hf, p0, p1, max_length_m=1.0)
    xy = p0[:, None] + s[..., None] * (p1 - p0)[:, None]
    z = hf.height_at(xy.reshape(-1, 2)).reshape(s.shape)
    v = valid > 0
    torch.testing.assert_close(h[v], z[v], atol=1e-12, rtol=0)
    # between consecutive breakpoints the terrain is linear: midpoints lie on the chords
    big = torch.where(v, s, torch.full_like(s, 2.0))
    ss = torch.cat([torch.zeros_like(s[:, :1]), big, torch.ones_like(s[:, :1])], 1).sort(1).values
    ss = torch.where(ss > 1.0, torch.ones_like(ss), ss)
    pts = p0[:, None] + ss[..., None] * (p1 - p0)[:, None]
    zs = hf.height_at(pts.reshape(-1, 2)).reshape(ss.shape)
    mid = 0.5 * (ss[:, 1:] + ss[:, :-1])
    zm = hf.height_at((p0[:, None] + mid[..., None] * (p1 - p0)[:, None]).reshape(-1, 2))
    torch.testing.assert_close(
        zm.reshape(mid.shape), 0.5 * (zs[:, 1:] + zs[:, :-1]), atol=1e-12, rtol=0
    )


def test_segment_hull_never_below_terrain_between_samples():
    hf = _hf(seed=4)
    p0, p1 = _segments(hf, 200, seed=5)
    z0 = hf.height_at(p0) + 0.01
    z1 = hf.height_at(p1) + 0.01
    a = torch.cat([p0, z0[:, None]], 1)
    b = torch.cat([p1, z1[:, None]], 1)
    for q in torch.linspace(0, 1, 21, dtype=torch.float64):
        sq = torch.full((200,), float(q), dtype=torch.float64)
        H, _, _ = segment_hull_at(hf, a, b, sq, iters=6)
        ground = hf.height_at(p0 + sq[:, None] * (p1 - p0))
        assert (ground - 1e-9 <= H).all()
