"""Pictures of saved frames: ``granwarp render DIR [--frame N | --all] [--color ...] [--beams]``.

Headless (matplotlib Agg), vectorized numpy, 2D after projection:

1. read ``frames/*.vtu`` through ``frames.pvd`` (:func:`granwarp.output.read_frame`): the tets (4 own
   points each), their cell fields (``grain``, ``fragment``, ``velocity``, ``damage``) and the intact
   beams (line cells);
2. keep the boundary triangles: a face is dropped when an intact beam joins its tet to the tet on the
   other side (the shared face of the beam's two tets is the face opposite the vertex farthest from
   the neighbour), so fragment surfaces and crack faces show and the inside of a fragment does not;
3. drop the faces turned away from the camera (every fragment surface is closed), shade each face
   by Lambert's law (``0.4 + 0.6 max(0, n . l)`` times its colour), sort back to front (painter's
   algorithm) and draw them as one ``PolyCollection`` in an orthographic view;
4. walls of ``config.toml`` whose inner side faces the camera are drawn behind the blocks, and
   ``--beams`` overlays the intact beams as lines between block centroids.

Colour modes: ``grain`` and ``fragment`` (qualitative, cycling), ``damage`` (fraction of each
block's beams broken, 0..1) and ``velocity`` (speed in m/s). ``--all`` renders every frame with one
camera and one colour scale and, when ``ffmpeg`` is on PATH, joins them into an MP4. The command
itself is :mod:`granwarp.cli.render`.
"""

from __future__ import annotations

import colorsys
import shutil
import subprocess
from pathlib import Path

import numpy as np

from .errors import GranwarpError
from .fragments import connected_components
from .output import pvd_entries, read_frame, read_run_config, refuse_run_file

COLORS = ("grain", "fragment", "damage", "velocity")
#: name -> (azimuth, elevation) in degrees; the camera looks at the bed from that direction
VIEWS = {"iso": (-60.0, 25.0), "front": (-90.0, 0.0), "side": (0.0, 0.0), "top": (-90.0, 90.0)}
#: faces of a tet: face k is opposite vertex k
_FACES = np.array([[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]])

__all__ = ["COLORS", "VIEWS", "boundary_faces", "render_frame", "render_run"]


# ----------------------------------------------------------------------------- geometry
def boundary_faces(verts, beams):
    """Faces to draw: (F,3,3) triangles (outward winding), (F,) block index, (F,3) outward unit normals.

    ``verts`` (N,4,3) tets; ``beams`` (M,2) intact beams: the face each beam crosses is dropped on both
    sides (the face of tet ``i`` opposite the vertex of ``i`` farthest from every vertex of ``j``).
    """
    n = len(verts)
    keep = np.ones((n, 4), dtype=bool)
    if len(beams):
        i, j = beams[:, 0], beams[:, 1]
        vi, vj = verts[i], verts[j]
        dist = np.linalg.norm(vi[:, :, None, :] - vj[:, None, :, :], axis=3)  # (M,4,4)
        keep[i, np.argmax(dist.min(axis=2), axis=1)] = False
        keep[j, np.argmax(dist.min(axis=1), axis=1)] = False
    block, face = np.nonzero(keep)
    tri = verts[block[:, None], _FACES[face]]  # (F,3,3)
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    apex = verts[block, face]
    inward = np.einsum("fi,fi->f", normal, apex - tri[:, 0]) > 0.0
    tri[inward] = tri[inward][:, ::-1]
    normal[inward] = -normal[inward]
    length = np.linalg.norm(normal, axis=1)
    normal = normal / np.maximum(length, 1e-300)[:, None]
    return tri, block, normal


def view_extent(points, view):
    """``(x0, x1, y0, y1)``: the view-plane box (m) of ``points`` (K,3) seen from ``view``."""
    right, up, _ = camera(view)
    x, y = points @ right, points @ up
    return float(x.min()), float(x.max()), float(y.min()), float(y.max())


def camera(view: str):
    """Orthonormal ``(right, up, forward)`` of a named view (forward points from the camera into the scene)."""
    az, el = np.radians(VIEWS[view])
    eye = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    forward = -eye
    right = np.cross(forward, [0.0, 0.0, 1.0])
    if np.linalg.norm(right) < 1e-9:  # looking straight down
        right = np.array([np.cos(az + np.pi / 2), np.sin(az + np.pi / 2), 0.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    return right, up, forward


# ----------------------------------------------------------------------------- colours
def _qualitative(labels):
    """(K,3) RGB for integer labels: hues spread by the golden ratio so that neighbouring labels differ."""
    labels = np.asarray(labels, dtype=np.int64)
    hue = (labels * 0.6180339887498949 + 0.08) % 1.0
    sat = 0.55 + 0.25 * ((labels // 7) % 2)
    val = 0.95 - 0.12 * ((labels // 3) % 2)
    return np.array([colorsys.hsv_to_rgb(h, s, v) for h, s, v in zip(hue, sat, val)]).reshape(-1, 3)


def block_values(color, fields, beams, block_count, rest_beams=None):
    """Per-block value to colour by: integer labels (grain, fragment), damage 0..1 or speed (m/s)."""
    if color == "grain":
        return np.asarray(fields.get("grain", np.zeros(block_count)), dtype=np.int64).reshape(-1)
    if color == "fragment":
        if "fragment" in fields:
            return np.asarray(fields["fragment"], dtype=np.int64).reshape(-1)
        return np.asarray(connected_components(block_count, beams), dtype=np.int64)
    if color == "damage":
        if "damage" in fields:
            return np.asarray(fields["damage"], dtype=np.float64).reshape(-1)
        if rest_beams is None:
            raise GranwarpError("this frame holds no 'damage' field and the first frame gives no beams to compare with")
        rest = np.bincount(np.asarray(rest_beams).ravel(), minlength=block_count)
        intact = np.bincount(np.asarray(beams).ravel(), minlength=block_count)
        return np.where(rest > 0, 1.0 - intact / np.maximum(rest, 1), 0.0)
    if color == "velocity":
        if "velocity" not in fields:
            raise GranwarpError("this frame holds no 'velocity' field: --color velocity needs it")
        return np.linalg.norm(np.asarray(fields["velocity"], dtype=np.float64).reshape(block_count, -1), axis=1)
    raise GranwarpError(f"--color must be one of {', '.join(COLORS)} (got {color!r})")


# ----------------------------------------------------------------------------- drawing
def _walls(run_dir: Path):
    try:
        cfg = read_run_config(run_dir)
    except GranwarpError:  # missing, unreadable, not TOML or not UTF-8: no walls drawn
        return []
    walls = []
    for w in cfg.get("walls", []) or []:
        try:
            p = np.asarray(w["point"], dtype=np.float64).reshape(3)
            nrm = np.asarray(w["normal"], dtype=np.float64).reshape(3)
        except (KeyError, TypeError, ValueError):
            continue
        if np.linalg.norm(nrm) > 0:
            walls.append((p, nrm / np.linalg.norm(nrm)))
    return walls


def _wall_quad(point, normal, lo, hi):
    """Corners (4,3) of the wall plane's patch under the bed's box ``lo..hi`` (m), 30% wider."""
    t1 = np.cross(normal, [1.0, 0.0, 0.0] if abs(normal[0]) < 0.9 else [0.0, 1.0, 0.0])
    t1 /= np.linalg.norm(t1)
    t2 = np.cross(normal, t1)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    a, b = (corners - point) @ t1, (corners - point) @ t2
    ca, cb = 0.5 * (a.min() + a.max()), 0.5 * (b.min() + b.max())
    ha, hb = 0.65 * (a.max() - a.min()), 0.65 * (b.max() - b.min())
    return np.array([point + (ca + sa * ha) * t1 + (cb + sb * hb) * t2 for sa, sb in ((-1, -1), (1, -1), (1, 1), (-1, 1))])


def render_frame(
    run_dir,
    frame=None,
    color="grain",
    beams=False,
    view="iso",
    out=None,
    size=(1200, 900),
    box=None,
    extent=None,
    vmax=None,
    rest_beams=None,
    data=None,
) -> Path:
    """Render one frame of ``run_dir`` to a PNG and return its path.

    Args:
        run_dir: a run folder (``frames.pvd``, ``frames/*.vtu``, ``config.toml``).
        frame: index into ``frames.pvd`` (negative from the end; default the last).
        color: one of :data:`COLORS`. beams: overlay the intact beams. view: one of :data:`VIEWS`.
        out: PNG path, or a folder for ``frame_NNNNN_COLOR.png`` (default ``run_dir/render``); a file
            the run wrote, or a path in its ``frames/``, is refused.
        size: (width, height) in pixels.
        box: ``(lo (3,), hi (3,))`` world box (m) the walls are drawn under (default: this frame's blocks).
        extent: ``(x0, x1, y0, y1)`` view-plane box (m) to frame (default: this frame's blocks).
        vmax: upper end of the speed scale (m/s) for ``velocity`` (default: this frame's largest).
        rest_beams: (B,2) beams of the intact model (total count for the title; damage of old frames).
        data: ``(verts, fields, beams)`` already read for this frame.
    """
    import matplotlib  # heavy and optional: imported when a picture is drawn

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection, PolyCollection
    from matplotlib.patches import Rectangle

    run_dir = Path(run_dir)
    if color not in COLORS:
        raise GranwarpError(f"--color must be one of {', '.join(COLORS)} (got {color!r})")
    if view not in VIEWS:
        raise GranwarpError(f"--view must be one of {', '.join(VIEWS)} (got {view!r})")
    width, height = (int(size[0]), int(size[1]))
    if width < 64 or height < 64:
        raise GranwarpError(f"--size must be at least 64x64 pixels (got {width}x{height})")
    entries = pvd_entries(run_dir)
    index = _frame_index(entries, frame, run_dir)
    t, name = entries[index]
    verts, fields, intact = data if data is not None else read_frame(run_dir / name)
    n = len(verts)
    if rest_beams is None:
        rest_beams = _rest_beams(run_dir, entries, index, intact)

    values = block_values(color, fields, intact, n, rest_beams)
    right, up, forward = camera(view)
    tri, block, normal = boundary_faces(verts, intact)
    facing = normal @ forward < 0.0
    tri, block, normal = tri[facing], block[facing], normal[facing]
    light = -forward + 0.6 * up - 0.35 * right
    light /= np.linalg.norm(light)
    shade = 0.4 + 0.6 * np.clip(normal @ light, 0.0, 1.0)

    cmap = norm = None
    if color in ("grain", "fragment"):
        labels, inverse = np.unique(values, return_inverse=True)
        base = _qualitative(labels)[inverse]
    else:
        cmap = matplotlib.colormaps["YlOrRd" if color == "damage" else "viridis"]
        top = 1.0 if color == "damage" else (vmax if vmax is not None else float(values.max()) if n else 1.0)
        norm = matplotlib.colors.Normalize(0.0, max(top, 1e-12))
        base = cmap(norm(values))[:, :3]
    rgb = np.clip(base[block] * shade[:, None], 0.0, 1.0)

    depth = tri.mean(axis=1) @ forward
    order = np.argsort(-depth, kind="stable")  # far first
    xy = np.stack([tri @ right, tri @ up], axis=2)[order]
    rgb = rgb[order]

    pts = verts.reshape(-1, 3)
    lo, hi = box if box is not None else (pts.min(axis=0), pts.max(axis=0))
    x0, x1, y0, y1 = extent if extent is not None else view_extent(pts, view)

    dpi = 100
    fig = plt.figure(figsize=(width / dpi, height / dpi), dpi=dpi)
    has_bar = color in ("damage", "velocity")
    font = float(np.clip(min(width, 1.4 * height) / 100.0, 6.0, 12.0))  # points
    line = 1.45 * font * dpi / 72.0 / height  # one text line, in figure height
    ax_w, ax_h = (0.80 if has_bar else 0.96), 1.0 - 3.6 * line - 0.02
    ax = fig.add_axes([0.02, 0.02, ax_w, ax_h])
    ax.set_axis_off()
    ax.set_aspect("equal")

    for point, wall_normal in _walls(run_dir):
        if wall_normal @ forward < -1e-6:  # its inside faces the camera: it lies behind the bed
            quad = _wall_quad(point, wall_normal, lo, hi)
            wall = PolyCollection([np.stack([quad @ right, quad @ up], axis=1)], facecolors=[(0.88, 0.88, 0.86)],
                                  edgecolors=[(0.62, 0.62, 0.6)], linewidths=0.8, zorder=0)
            ax.add_collection(wall)
            # let the wall run under the colour bar rather than stop at the axes' edge
            wall.set_clip_path(Rectangle((0.0, 0.0), 1.0, 0.02 + ax_h, transform=fig.transFigure))
    alpha = 0.45 if beams else 1.0
    faces = PolyCollection(xy, facecolors=np.column_stack([rgb, np.full(len(rgb), alpha)]), edgecolors="none",
                           antialiaseds=False, zorder=1)
    ax.add_collection(faces)
    if beams and len(intact):
        centroid = verts.mean(axis=1)
        seg = centroid[intact]
        seg_xy = np.stack([seg @ right, seg @ up], axis=2)
        ax.add_collection(LineCollection(seg_xy, colors=[(0.1, 0.1, 0.15, 0.8)], linewidths=0.5, zorder=2))

    cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
    aspect = ax_w * width / (ax_h * height)  # of the axes box, width / height
    half_w = 0.54 * max(x1 - x0, (y1 - y0) * aspect, 1e-9)
    half_h = half_w / aspect
    ax.set_xlim(cx - half_w, cx + half_w)
    ax.set_ylim(cy - half_h, cy + half_h)

    heading = f"{run_dir.name}   frame {index}   t = {_time_text(t)}"
    facts = []
    total = len(rest_beams) if rest_beams is not None else None
    if total:
        facts.append(f"broken {100.0 * (1.0 - len(intact) / total):.1f}% of {total} beams")
    if "fragment" in fields or color == "fragment":
        frags = len(np.unique(values)) if color == "fragment" else len(np.unique(fields["fragment"]))
        facts.append(f"{frags} fragment{'s' if frags != 1 else ''}")
    top = 1.0 - 0.4 * line
    fig.text(0.5, top, heading, ha="center", va="top", fontsize=font, weight="bold")
    fig.text(0.5, top - line, ",  ".join(facts), ha="center", va="top", fontsize=font)
    detail = f"{n} blocks, colour: {_color_text(color)}, view: {view}" + (", intact beams" if beams else "")
    fig.text(0.5, top - 2.0 * line, detail, ha="center", va="top", fontsize=0.8 * font, color="0.4")
    if has_bar:
        cax = fig.add_axes([0.86, 0.15, 0.025, 0.6 * ax_h])
        sm = matplotlib.cm.ScalarMappable(norm=norm, cmap=cmap)
        bar = fig.colorbar(sm, cax=cax)
        bar.ax.tick_params(labelsize=0.8 * font)
        bar.set_label("broken fraction of the block's beams" if color == "damage" else "speed (m/s)", fontsize=0.85 * font)

    out_path = _out_path(run_dir, out, index, color)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_path, dpi=dpi)
    plt.close(fig)
    return out_path


def _time_text(t):
    if not np.isfinite(t):
        return "?"
    if t == 0.0:
        return "0 s"
    if abs(t) < 1e-3:
        return f"{t * 1e6:.4g} us"
    if abs(t) < 1.0:
        return f"{t * 1e3:.4g} ms"
    return f"{t:.4g} s"


def _color_text(color):
    return {"grain": "grain", "fragment": "fragment", "damage": "damage", "velocity": "speed"}[color]


def _frame_index(entries, frame, run_dir):
    index = len(entries) - 1 if frame is None else frame
    if isinstance(index, bool) or not isinstance(index, (int, np.integer)):
        raise GranwarpError(f"--frame must be an integer index into frames.pvd, got {frame!r}")
    if not -len(entries) <= index < len(entries):
        raise GranwarpError(
            f"--frame {index} is out of range: {run_dir}/frames.pvd lists {len(entries)} frame(s), "
            f"indices 0..{len(entries) - 1} (or -{len(entries)}..-1)"
        )
    return int(index) % len(entries)


def _rest_beams(run_dir, entries, index, intact):
    """Beams of the intact model: those of the first frame (every beam holds at t = 0), or None."""
    if index == 0:
        return intact
    first = run_dir / entries[0][1]
    if not first.is_file():
        return None
    try:
        return read_frame(first).beams
    except GranwarpError:
        return None


def _out_path(run_dir, out, index, color):
    name = f"frame_{index:05d}_{color}.png"
    if out is None:
        return run_dir / "render" / name
    out = Path(out)
    if out.suffix.lower() == ".png":
        return refuse_run_file(out, run_dir)
    return refuse_run_file(out / name, run_dir)


def render_run(run_dir, color="grain", beams=False, view="iso", out=None, size=(1200, 900), fps=8, log=None):
    """Render every frame of ``run_dir`` with one camera and colour scale into ``out`` (default
    ``run_dir/render/COLOR``) as ``frame_NNNNN.png``; with ``ffmpeg`` on PATH also ``COLOR.mp4`` there.

    Returns ``(list of PNG paths, video path or None)``."""
    run_dir = Path(run_dir)
    folder = Path(out) if out is not None else run_dir / "render" / color
    if folder.suffix.lower() == ".png":
        raise GranwarpError(f"--all writes a sequence: --out must be a folder, not {folder}")
    refuse_run_file(folder / f"{color}.mp4", run_dir)
    entries = pvd_entries(run_dir)
    lo, hi, vmax = np.full(3, np.inf), np.full(3, -np.inf), 0.0
    ext = [np.inf, -np.inf, np.inf, -np.inf]
    for _, name in entries:  # first pass: one camera box and one speed scale for the whole sequence
        verts, fields, _ = read_frame(run_dir / name)
        pts = verts.reshape(-1, 3)
        lo, hi = np.minimum(lo, pts.min(axis=0)), np.maximum(hi, pts.max(axis=0))
        e = view_extent(pts, view)
        ext = [min(ext[0], e[0]), max(ext[1], e[1]), min(ext[2], e[2]), max(ext[3], e[3])]
        if "velocity" in fields and len(verts):
            vmax = max(vmax, float(np.linalg.norm(np.asarray(fields["velocity"]).reshape(len(verts), -1), axis=1).max()))
    rest = read_frame(run_dir / entries[0][1]).beams
    paths = []
    for k in range(len(entries)):
        path = render_frame(run_dir, k, color, beams, view, folder / f"frame_{k:05d}.png", size, (lo, hi), ext,
                            vmax or None, rest)
        paths.append(path)
        if log:
            log(f"granwarp: wrote {path}")
    video = None
    ffmpeg = shutil.which("ffmpeg")
    if ffmpeg and paths:
        video = folder / f"{color}.mp4"
        cmd = [ffmpeg, "-y", "-loglevel", "error", "-framerate", str(fps), "-i", str(folder / "frame_%05d.png"),
               "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2", "-pix_fmt", "yuv420p", str(video)]
        done = subprocess.run(cmd, check=False, capture_output=True, text=True)
        if done.returncode != 0:
            if log:
                log(f"granwarp: ffmpeg failed ({done.stderr.strip().splitlines()[-1] if done.stderr.strip() else done.returncode}); images kept")
            video = None
    elif paths and log:
        log("granwarp: MP4 skipped: ffmpeg is not on PATH (the PNG frames are written)")
    return paths, video
