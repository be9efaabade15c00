"""The perception step as a researcher would write it in Python: numpy + onnxruntime.

This is the reference `supervisor bench perception --vs-python` (and `perception_proc bench
perception --vs-python`) times against the Rust pipeline. The Rust side writes the rendered
frames, the prepared model's path and every parameter to a folder (`frames.json` plus `.npy`
images), runs this script on them with the same ONNX Runtime version and thread count, and
compares both the time per frame and the estimates.

Stages mirrored, one for one, from the Rust coarse step `Perception::step` (refinement off):

  preprocess  perception_proc/src/preprocess.rs  `model_input`: largest centred square,
              antialiased triangle (PIL BILINEAR) resize to S x S, /255, ImageNet mean/std,
              planar [1, 3, S, S]
  inference   perception_proc/src/model.rs  `Dino::features_in`: one ONNX Runtime run of the
              prepared graph (outputs cls, descriptors, saliency), L2-normalised CLS and
              descriptors, min-max saliency
  matching    perception_proc/src/align.rs  `prepare_view` (5x5 median depth per patch centre,
              4x4 depth samples per patch, RANSAC support plane + least-squares refit,
              foreground = above the plane by min_height_m and salient, log-binned
              descriptors on the dilated foreground) and `correspond` (best buddies by one
              GEMM, k-means++ diversity selection down to K on the patch's own cell)
  fit         perception_proc/src/align.rs `fit` + rigid.rs `ransac`: sub-patch parabola
              peak, lifting with depth and intrinsics, RANSAC over 3-pair samples (distance
              consistency gate), 4-DOF (rotation about the world vertical) or 6-DOF Kabsch,
              two least-squares refits on the consensus set

Random choices (plane RANSAC, k-means seeding, rigid RANSAC) use numpy's generator, not the
Rust one, so estimates agree within a tolerance rather than bit for bit; the Rust side
prints the difference.

Threads: ONNX Runtime gets `threads` intra-op threads (as the Rust session), one inter-op
thread, sequential execution. numpy's BLAS is held to one thread, as the Rust matching
(ndarray without BLAS) is single-threaded; on 2 cores, BLAS threads also compete with
ONNX Runtime's (see the shared ENVIRONMENT notes).

Timing: after the warm-up frames the script prints `ready`, then runs `rounds` shares of
the frames, each after a line on stdin, printing `done` after each: the Rust side runs its
share in between, so both sample the same machine load.

Usage: perception_reference.py FRAMES_DIR OUT_JSON
"""

import os

# Before numpy loads its BLAS.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import onnxruntime as ort  # noqa: E402

PATCH = 14
MEAN = np.array([0.485, 0.456, 0.406], np.float32)
STD = np.array([0.229, 0.224, 0.225], np.float32)
LOG_BINNED_CELLS = 17
SAMPLES = 4
COMPASS = [(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)]


class AlignFailed(Exception):
    """No estimate for this frame (the Rust side's AlignError)."""


def rnd(x):
    """Rust's f64::round: halves away from zero."""
    return np.sign(x) * np.floor(np.abs(x) + 0.5)


def upper_median(v):
    """The element at len/2 of the sorted values (Rust's select_nth_unstable at len/2)."""
    v = np.asarray(v)
    if v.size == 0:
        return None
    return float(np.partition(v, v.size // 2)[v.size // 2])


# ---------------------------------------------------------------- preprocess


class CropMap:
    """Model pixels -> frame pixels: frame = offset + (model + 0.5) * scale - 0.5."""

    def __init__(self, width, height, size):
        side = min(width, height)
        self.x0 = (width - side) // 2
        self.y0 = (height - side) // 2
        self.side = side
        self.scale = side / size
        self.size = size
        self.grid = size // PATCH

    def patch_point(self, row, col):
        u = self.x0 + (col * PATCH + PATCH / 2.0) * self.scale - 0.5
        v = self.y0 + (row * PATCH + PATCH / 2.0) * self.scale - 0.5
        return u, v

    def patch_pixels(self):
        return PATCH * self.scale


def resize_taps(src_len, dst_len):
    """PIL-style antialiased triangle filter: per output pixel, the source indices and
    normalised weights of its taps (padded with zero weights to one common width)."""
    scale = src_len / dst_len
    support = max(scale, 1.0)
    centre = (np.arange(dst_len) + 0.5) * scale
    lo = np.maximum(np.floor(centre - support + 0.5), 0).astype(np.int64)
    hi = np.minimum(np.floor(centre + support + 0.5), src_len).astype(np.int64)
    idx = lo[:, None] + np.arange((hi - lo).max())[None]
    taps = np.maximum(1.0 - np.abs((idx + 0.5 - centre[:, None]) / support), 0.0)
    taps = np.where(idx < hi[:, None], taps, 0.0).astype(np.float32)
    taps /= np.maximum(taps.sum(axis=1, keepdims=True), np.finfo(np.float32).tiny)
    return np.minimum(idx, src_len - 1), taps


def model_input(rgb, cmap):
    sq = rgb[cmap.y0 : cmap.y0 + cmap.side, cmap.x0 : cmap.x0 + cmap.side].astype(np.float32)
    idx, taps = resize_taps(cmap.side, cmap.size)
    # Horizontal pass then vertical, as the Rust resize: gather each output's taps and sum.
    horiz = np.einsum("yxtc,xt->yxc", sq[:, idx], taps)
    out = np.einsum("ytxc,yt->yxc", horiz[idx], taps)
    out = (out / 255.0 - MEAN) / STD
    return np.ascontiguousarray(out.transpose(2, 0, 1)[None], dtype=np.float32)


# ---------------------------------------------------------------- inference


def open_session(model, threads):
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    return ort.InferenceSession(model, opts, providers=["CPUExecutionProvider"])


def l2_rows(x):
    n = np.linalg.norm(x, axis=-1, keepdims=True)
    return np.where(n > 1e-12, x / np.maximum(n, 1e-12), x)


def features(session, rgb, size):
    cmap = CropMap(rgb.shape[1], rgb.shape[0], size)
    t0 = time.perf_counter()
    x = model_input(rgb, cmap)
    t1 = time.perf_counter()
    cls, desc, sal = session.run(["cls", "descriptors", "saliency"], {"input_image": x})
    g = cmap.grid
    cls = l2_rows(cls.reshape(-1))
    dim = cls.size
    desc = l2_rows(desc.reshape(g * g, dim))
    sal = sal.reshape(g * g)
    span = sal.max() - sal.min()
    sal = (sal - sal.min()) / span if span > 1e-12 else np.zeros_like(sal)
    t2 = time.perf_counter()
    f = {"cls": cls, "desc": desc, "sal": sal, "map": cmap}
    return f, (t1 - t0) * 1e3, (t2 - t1) * 1e3


# ---------------------------------------------------------------- lifting


class Depth:
    def __init__(self, depth, scale, k):
        self.depth = depth
        self.scale = scale
        self.fx, self.fy, self.cx, self.cy = k["fx"], k["fy"], k["cx"], k["cy"]

    def points_near(self, u, v, r):
        """Camera points at pixels (u, v) from the median of valid depth in the (2r+1)^2
        window; NaN rows where fewer than a third of the window is valid."""
        u = np.asarray(u, np.float64).reshape(-1)
        v = np.asarray(v, np.float64).reshape(-1)
        h, w = self.depth.shape
        off = np.arange(-r, r + 1)
        xs = rnd(u)[:, None, None] + off[None, None, :]
        ys = rnd(v)[:, None, None] + off[None, :, None]
        xs, ys = np.broadcast_arrays(xs, ys)
        inside = (xs >= 0) & (ys >= 0) & (xs < w) & (ys < h) & np.isfinite(xs) & np.isfinite(ys)
        xi = np.where(inside, xs, 0).astype(np.int64)
        yi = np.where(inside, ys, 0).astype(np.int64)
        d = np.where(inside, self.depth[yi, xi], 0).reshape(len(u), -1).astype(np.float64)
        valid = d != 0
        count = valid.sum(axis=1)
        d = np.where(valid, d * self.scale, np.inf)
        d.sort(axis=1)
        window = (2 * r + 1) ** 2
        ok = (count > 0) & (count * 3 >= window)
        z = np.where(ok, d[np.arange(len(u)), np.minimum(count // 2, window - 1)], np.nan)
        return np.stack([(u - self.cx) * z / self.fx, (v - self.cy) * z / self.fy, z], axis=1)


def plane_through(a, b, c):
    """Planes (n, d) through point triples, n towards the camera; rows with n = 0 are NaN."""
    n = np.cross(b - a, c - a)
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    n = np.where(norm > 1e-9, n / np.where(norm > 1e-9, norm, 1.0), np.nan)
    d = -np.sum(n * a, axis=1)
    flip = np.where(d < 0, -1.0, 1.0)
    return n * flip[:, None], d * flip


def dominant_plane(points, threshold, iterations, min_fraction, rng):
    if len(points) < 3:
        return None
    idx = rng.integers(0, len(points), size=(iterations, 3))
    n, d = plane_through(points[idx[:, 0]], points[idx[:, 1]], points[idx[:, 2]])
    good = np.isfinite(d)
    if not good.any():
        return None
    n, d = n[good], d[good]
    counts = (np.abs(n @ points.T + d[:, None]) < threshold).sum(axis=1)
    best = int(np.argmax(counts))
    if counts[best] < min_fraction * len(points):
        return None
    inl = points[np.abs(points @ n[best] + d[best]) < threshold]
    c = inl.mean(axis=0)
    evals, evecs = np.linalg.eigh((inl - c).T @ (inl - c))
    normal = evecs[:, 0]
    dd = -normal @ c
    if dd < 0:
        normal, dd = -normal, -dd
    return normal, dd


def dilate(mask, g):
    m = np.pad(mask.reshape(g, g), 1)
    out = np.zeros((g, g), bool)
    for dr in (-1, 0, 1):
        for dc in (-1, 0, 1):
            out |= m[1 + dr : 1 + dr + g, 1 + dc : 1 + dc + g]
    return out.reshape(-1)


def log_binned(desc, g, keep):
    """17-cell descriptors (3x3 neighbourhood + 3x3-pooled cells at offset 3), clamped at the
    border, L2-normalised; zero outside `keep`."""
    dim = desc.shape[1]
    grid = desc.reshape(g, g, dim)
    pad = np.pad(grid, ((1, 1), (1, 1), (0, 0)), mode="edge")
    pooled = sum(pad[1 + dr : 1 + dr + g, 1 + dc : 1 + dc + g] / 9.0
                 for dr in (-1, 0, 1) for dc in (-1, 0, 1))
    rows, cols = np.divmod(np.flatnonzero(keep), g)
    clamp = lambda x: np.clip(x, 0, g - 1)  # noqa: E731
    cells = [grid[clamp(rows + dr), clamp(cols + dc)] for dr in (-1, 0, 1) for dc in (-1, 0, 1)]
    cells += [pooled[clamp(rows + 3 * dr), clamp(cols + 3 * dc)] for dr, dc in COMPASS]
    out = np.zeros((g * g, LOG_BINNED_CELLS * dim), np.float32)
    out[keep] = l2_rows(np.concatenate(cells, axis=1))
    return out


def prepare_view(f, depth, world_from_camera, cfg, rng):
    cmap, g = f["map"], f["map"].grid
    rows, cols = np.divmod(np.arange(g * g), g)
    u, v = cmap.patch_point(rows, cols)
    points = depth.points_near(u, v, cfg["depth_window"])
    has_point = np.isfinite(points[:, 2])
    if not has_point.any():
        raise AlignFailed("no depth")
    step = cmap.patch_pixels() / SAMPLES
    offs = (np.arange(SAMPLES) + 0.5 - SAMPLES / 2.0) * step
    du = np.tile(offs, SAMPLES)
    dv = np.repeat(offs, SAMPLES)
    samples = depth.points_near(u[:, None] + du, v[:, None] + dv, 0).reshape(g * g, -1, 3)
    sample_ok = np.isfinite(samples[:, :, 2])
    flat = samples[sample_ok]
    median_z = upper_median(flat[:, 2]) if len(flat) else 0.5
    plane = dominant_plane(flat, max(0.01 * median_z, 0.004), 150, 0.3, rng)
    n_samples = sample_ok.sum(axis=1)
    if plane is None:
        depth_ok = n_samples > 0
    else:
        heights = np.where(sample_ok, samples @ plane[0] + plane[1], -np.inf)
        up = (heights > cfg["min_height_m"]).sum(axis=1)
        depth_ok = (n_samples > 0) & (up * 2 >= n_samples)
    salient = f["sal"] > cfg["saliency_threshold"]
    fg = {"depth": depth_ok, "saliency": salient, "both": depth_ok & salient}[cfg["foreground"]]
    mask = fg & has_point
    if not mask.any():
        raise AlignFailed("no foreground")
    desc = log_binned(f["desc"], g, dilate(mask, g)) if cfg["log_binned"] else f["desc"]
    fg_z = upper_median(points[mask, 2])
    rot = world_from_camera[:3, :3]
    vertical = rot.T @ np.array([0.0, 0.0, 1.0])
    return {
        "desc": desc, "sal": f["sal"], "points": points, "mask": mask, "grid": g, "map": cmap,
        "vertical": vertical / np.linalg.norm(vertical), "depth": depth,
        "footprint": cmap.patch_pixels() * (fg_z if fg_z is not None else median_z) / depth.fx,
    }


# ---------------------------------------------------------------- matching


def best_buddies(a, b):
    ia, ib = np.flatnonzero(a["mask"]), np.flatnonzero(b["mask"])
    sim = a["desc"][ia] @ b["desc"][ib].T
    row_best = sim.argmax(axis=1)
    col_best = sim.argmax(axis=0)
    r = np.flatnonzero(col_best[row_best] == np.arange(len(ia)))
    c = row_best[r]
    sal = 0.5 * (a["sal"][ia[r]] + b["sal"][ib[c]])
    return ia[r], ib[c], sal


def kmeans(x, k, rounds, rng):
    n = len(x)
    centres = np.zeros((k, x.shape[1]), np.float32)
    centres[0] = x[rng.integers(n)]
    d2 = ((x - centres[0]) ** 2).sum(axis=1)
    for c in range(1, k):
        cum = np.cumsum(d2)
        chosen = min(int(np.searchsorted(cum, rng.random() * cum[-1])), n - 1)
        centres[c] = x[chosen]
        d2 = np.minimum(d2, ((x - centres[c]) ** 2).sum(axis=1))
    labels = np.zeros(n, np.int64)
    for _ in range(rounds):
        dist = (x * x).sum(1)[:, None] - 2.0 * x @ centres.T + (centres * centres).sum(1)[None]
        labels = dist.argmin(axis=1)
        for c in range(k):
            members = labels == c
            if members.any():
                centres[c] = x[members].mean(axis=0)
    return labels


def correspond(b, live, cfg, rng):
    need = max(cfg["min_inliers"], 3)
    pa, pb, sal = best_buddies(b, live)
    if len(pa) < need:
        raise AlignFailed(f"{len(pa)} best buddies")
    k = cfg["pairs"]
    if len(pa) <= k or k == 0:
        return pa, pb, len(pa)
    dim = b["desc"].shape[1]
    part = slice(4 * (dim // LOG_BINNED_CELLS), 5 * (dim // LOG_BINNED_CELLS)) if cfg[
        "log_binned"] else slice(0, dim)
    x = np.concatenate([b["desc"][pa][:, part], live["desc"][pb][:, part]], axis=1)
    labels = kmeans(x, k, 8, rng)
    keep = []
    for c in range(k):
        members = np.flatnonzero(labels == c)
        if len(members):
            keep.append(members[np.argmax(sal[members])])
    keep = np.array(keep, np.int64)
    return pa[keep], pb[keep], len(pa)


# ---------------------------------------------------------------- fit


def parabola_peak(left, centre, right):
    curvature = left - 2.0 * centre + right
    ok = np.isfinite(left) & np.isfinite(right) & (curvature < -1e-6)
    safe = np.where(ok, curvature, -1.0)
    return np.where(ok, np.clip(0.5 * (left - right) / safe, -0.5, 0.5), 0.0)


def refined_points(b, live, pa, pb, window):
    """Live points where each bottleneck descriptor peaks below the patch grid."""
    g = live["grid"]
    r, c = np.divmod(pb, g)
    d = b["desc"][pa]

    def sim(rr, cc):
        inside = (rr >= 0) & (cc >= 0) & (rr < g) & (cc < g)
        idx = np.where(inside, rr * g + cc, 0)
        s = np.einsum("ij,ij->i", d, live["desc"][idx])
        return np.where(inside, s, np.nan)

    centre = sim(r, c)
    dr = parabola_peak(sim(r - 1, c), centre, sim(r + 1, c))
    dc = parabola_peak(sim(r, c - 1), centre, sim(r, c + 1))
    u, v = live["map"].patch_point(r + dr, c + dc)
    return live["depth"].points_near(u, v, window)


def spread_ok(p):
    """(batch, m, 3) point sets -> whether each pins down a rotation (not coincident or
    collinear: RMS along the first two principal axes >= 1 mm)."""
    c = p - p.mean(axis=1, keepdims=True)
    ev = np.linalg.eigvalsh(np.einsum("bmi,bmj->bij", c, c))[:, ::-1]
    rms = np.sqrt(np.maximum(ev, 0.0) / p.shape[1])
    return (rms[:, 0] >= 1e-3) & (rms[:, 1] >= 1e-3)


def axis_rotation(axis, angle):
    """Rodrigues: (batch,) angles about one unit axis -> (batch, 3, 3)."""
    kx = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    s, c = np.sin(angle)[:, None, None], np.cos(angle)[:, None, None]
    return np.eye(3)[None] + s * kx[None] + (1 - c) * (kx @ kx)[None]


def fit_batch(src, dst, dof, axis):
    """Least-squares rigid fits of (batch, m, 3) pairs: (R, t, valid)."""
    cs, cd = src.mean(axis=1), dst.mean(axis=1)
    a, b = src - cs[:, None], dst - cd[:, None]
    valid = spread_ok(src) & spread_ok(dst)
    if dof == "4":
        a = a - (a @ axis)[..., None] * axis
        b = b - (b @ axis)[..., None] * axis
        cos = np.einsum("bmi,bmi->b", a, b)
        sin = np.cross(a, b) @ axis
        sin = sin.sum(axis=1)
        valid &= np.hypot(sin, cos) >= 1e-12
        rot = axis_rotation(axis, np.arctan2(sin, cos))
    else:
        h = np.einsum("bmi,bmj->bij", a, b)
        uu, _, vt = np.linalg.svd(h)
        v = vt.transpose(0, 2, 1)
        sign = np.sign(np.linalg.det(v @ uu.transpose(0, 2, 1)))
        fix = np.tile(np.eye(3), (len(src), 1, 1))
        fix[:, 2, 2] = sign
        rot = v @ fix @ uu.transpose(0, 2, 1)
    t = cd - np.einsum("bij,bj->bi", rot, cs)
    return rot, t, valid


def ransac(src, dst, cfg, axis, threshold, rng):
    need = max(cfg["min_inliers"], 3)
    n = len(src)
    if n < need:
        raise AlignFailed(f"{n} point pairs")
    if not (spread_ok(src[None])[0] and spread_ok(dst[None])[0]):
        raise AlignFailed("degenerate points")
    ijk = rng.integers(0, n, size=(max(cfg["ransac_iterations"], 1), 3))
    distinct = (ijk[:, 0] != ijk[:, 1]) & (ijk[:, 1] != ijk[:, 2]) & (ijk[:, 0] != ijk[:, 2])
    s, d = src[ijk], dst[ijk]
    # Rigid motion keeps distances: drop samples that cannot be one consistent motion.
    ds = np.linalg.norm(s - np.roll(s, -1, axis=1), axis=2)
    dd = np.linalg.norm(d - np.roll(d, -1, axis=1), axis=2)
    consistent = (np.abs(ds - dd) <= 2.0 * threshold).all(axis=1)
    keep = distinct & consistent
    s, d = s[keep], d[keep]
    best = np.zeros(n, bool)
    if len(s):
        rot, t, valid = fit_batch(s, d, cfg["dof"], axis)
        moved = np.einsum("bij,nj->bni", rot, src) + t[:, None]
        inl = np.linalg.norm(moved - dst[None], axis=2) < threshold
        counts = np.where(valid, inl.sum(axis=1), -1)
        if counts.max() >= 0:
            best = inl[int(np.argmax(counts))]
    mask, rot, t = best, np.eye(3), np.zeros(3)
    for _ in range(2):
        if mask.sum() < need:
            break
        r1, t1, ok = fit_batch(src[mask][None], dst[mask][None], cfg["dof"], axis)
        if not ok[0]:
            raise AlignFailed("degenerate consensus set")
        rot, t = r1[0], t1[0]
        mask = np.linalg.norm(src @ rot.T + t - dst, axis=1) < threshold
    if mask.sum() < need:
        raise AlignFailed(f"no consensus ({mask.sum()} of {n})")
    return rot, t, int(mask.sum())


def align(bottleneck, live, cfg, rng):
    pa, pb, candidates = correspond(bottleneck, live, cfg, rng)
    t_match = time.perf_counter()
    src = bottleneck["points"][pa]
    dst = live["points"][pb]
    if cfg["subpatch"]:
        refined = refined_points(bottleneck, live, pa, pb, cfg["depth_window"])
        dst = np.where(np.isfinite(refined[:, 2:3]), refined, dst)
    ok = np.isfinite(src[:, 2]) & np.isfinite(dst[:, 2])
    src, dst = src[ok], dst[ok]
    threshold = cfg["ransac_threshold_m"] or cfg["ransac_threshold_patches"] * live["footprint"]
    rot, t, inliers = ransac(src, dst, cfg, live["vertical"], threshold, rng)
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = rot, t
    return pose, inliers, candidates, t_match


# ---------------------------------------------------------------- driver


def load_frame(folder, stem, meta):
    rgb = np.load(os.path.join(folder, stem + ".rgb.npy"))
    depth = np.load(os.path.join(folder, stem + ".depth.npy"))
    pose = np.array(meta["world_from_camera"], np.float64).reshape(4, 4)
    return rgb, Depth(depth, meta["depth_scale"], meta["intrinsics"]), pose


def step(session, size, bottleneck, rgb, depth, pose, cfg, rng):
    """One live frame -> (estimate or None, stage times ms, detail)."""
    t0 = time.perf_counter()
    f, pre_ms, inf_ms = features(session, rgb, size)
    t1 = time.perf_counter()
    out = {"cls": f["cls"]}
    try:
        live = prepare_view(f, depth, pose, cfg, rng)
        pose_est, inliers, candidates, t_match = align(bottleneck, live, cfg, rng)
        out.update(camera_delta=pose_est, inliers=inliers, candidates=candidates,
                   foreground=int(live["mask"].sum()))
    except AlignFailed as e:
        t_match = time.perf_counter()
        out["error"] = str(e)
    t2 = time.perf_counter()
    times = {"preprocess": pre_ms, "inference": inf_ms, "matching": (t_match - t1) * 1e3,
             "fit": (t2 - t_match) * 1e3, "total": (t2 - t0) * 1e3}
    return out, times


def main(folder, out_path):
    with open(os.path.join(folder, "frames.json")) as fh:
        spec = json.load(fh)
    cfg, size = spec["align"], spec["input_size"]
    session = open_session(spec["model"], spec["threads"])
    rng = np.random.default_rng(cfg["seed"])
    rgb, depth, pose = load_frame(folder, "bottleneck", spec["bottleneck"])
    f, _, _ = features(session, rgb, size)
    bottleneck = prepare_view(f, depth, pose, cfg, rng)
    lives = [load_frame(folder, m["stem"], m) for m in spec["live"]]
    results, samples = [None] * len(lives), []

    def run(first, count, timed):
        for i in range(first, first + count):
            k = i % len(lives)
            out, times = step(session, size, bottleneck, *lives[k], cfg, rng)
            if timed:
                samples.append(times)
            if results[k] is None:
                results[k] = out

    warmup, frames, rounds = spec["warmup"], spec["frames"], spec["rounds"]
    run(0, warmup, False)
    # Rounds alternate with the Rust side's (one line on stdin each), so a change in the
    # machine's load hits both sides alike.
    print("ready", flush=True)
    for r in range(rounds):
        if not sys.stdin.readline():
            sys.exit("the Rust side went away")
        first, last = frames * r // rounds, frames * (r + 1) // rounds
        run(warmup + first, last - first, True)
        print("done", flush=True)
    report = {
        "onnxruntime": ort.__version__,
        "numpy": np.__version__,
        "python": sys.version.split()[0],
        "samples_ms": {k: [s[k] for s in samples] for k in samples[0]},
        "bottleneck_foreground": int(bottleneck["mask"].sum()),
        "estimates": [
            {
                "cls": r["cls"].tolist(),
                "camera_delta": r["camera_delta"].reshape(-1).tolist() if "camera_delta" in r
                else None,
                "inliers": r.get("inliers"),
                "candidates": r.get("candidates"),
                "foreground": r.get("foreground"),
                "error": r.get("error"),
            }
            for r in results
        ],
    }
    with open(out_path, "w") as fh:
        json.dump(report, fh)


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit("usage: perception_reference.py FRAMES_DIR OUT_JSON")
    main(sys.argv[1], sys.argv[2])
