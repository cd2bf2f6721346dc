# Copyright 2026 The mcis_ros authors
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.

"""
Render a ``MotionSequence`` to an animated GIF, an MP4 or a PNG contact sheet.

What a picture shows
--------------------
One 3D perspective view (matplotlib Agg, no display) of a floor grid at y = 0 and every
drawn character as a stick figure: bones as thick lines along the kinematic chains, joints as
small darker dots, the head as a bigger dot. Optional extras: a fading ground track of each
pelvis over the last ``trail_s`` seconds, and thin lines between the pelvises of partners.
The title line gives the sequence name and the frame time; an optional caption per frame
goes at the bottom; a legend lists character ids in their colours (``by_character`` only).

Camera
------
Fixed over the whole render, so that motion reads as motion: it frames the extent of every
drawn character over the rendered frames (the floor is centred on it, grid lines at whole
multiples of the spacing so that the origin is on one), and
looks across the main horizontal spread of the pelvises (so that a dancing pair stands side
by side rather than one behind the other), from the side most characters face. Characters
are depth-sorted per frame so that the nearer one is drawn on top.

Colours
-------
``by_character``: character ``i`` gets ``character_colour(i)`` (tab10 without its grey).
``by_group``: the characters linked by ``partners`` in the clip that contains the frame share
the colour of their lowest index; unpaired characters keep their own colour, so groups are
distinct. Virtual characters are grey and semi-transparent (``virtual='ghost'``), not drawn
(``'hide'``) or drawn like the others (``'show'``). Characters not ``active`` in the clip are
not drawn. ``character_styles`` returns exactly what is drawn for a frame.

Formats (by suffix)
-------------------
``.gif``: every rendered frame, looping, through imageio's pillow plugin, with one fixed
palette built from the drawing colours (small files, no colour flicker; GIF stores delays in
1/100 s, so 15 fps plays at 1/0.07 s). ``.mp4``: H.264 through imageio-ffmpeg. ``.png``: a
contact sheet of ``sheet_frames`` frames evenly spaced over the rendered range, in rows of
``sheet_columns`` (``sheet_frames=1``: the single frame at ``start_s``).

Rendering is one figure whose artists are updated per frame (``set_data_3d``); frames are
decimated to ``render_fps``.
"""

from dataclasses import dataclass
import math
from pathlib import Path
import time
from typing import Callable, List, Optional, Sequence, Tuple, Union

from mcis_ros.core.config import ConfigError
from mcis_ros.core.motion.sequence import MotionSequence
from mcis_ros.core.motion.skeleton import JOINT_INDEX, KINEMATIC_CHAINS, L_HIP, PELVIS, R_HIP
import numpy as np

FORMATS = ('.gif', '.mp4', '.png')
COLOUR_MODES = ('by_character', 'by_group')
VIRTUAL_MODES = ('ghost', 'hide', 'show')

# tab10 without its grey, which is kept for virtual characters.
PALETTE: Tuple[str, ...] = ('#1f77b4', '#ff7f0e', '#2ca02c', '#d62728', '#9467bd', '#8c564b',
                            '#e377c2', '#bcbd22', '#17becf')
GHOST_COLOUR = '#7f7f7f'
GHOST_ALPHA = 0.35
BACKGROUND = '#ffffff'
FLOOR_COLOUR = '#f1f1ee'
GRID_COLOUR = '#c4c4c0'
TEXT_COLOUR = '#222222'
PARTNER_LINE_COLOUR = '#444444'
HEAD = JOINT_INDEX['head']

Rgba = Tuple[float, float, float, float]
Captions = Union[None, Sequence[str], Callable[[int], str]]


class RenderError(ValueError):
    """The sequence, frame range or output cannot be rendered; the message says why."""


@dataclass(frozen=True)
class RenderConfig:
    """How a sequence is drawn and which part of it; validated on construction."""

    render_fps: float = 15.0
    colour: str = 'by_character'
    virtual: str = 'ghost'
    trail_s: float = 1.5            # 0: no pelvis trails
    partner_lines: bool = False
    start_s: float = 0.0
    duration_s: Optional[float] = None  # None: to the end of the sequence
    width_px: int = 640
    height_px: int = 480
    dpi: int = 100
    elev_deg: float = 22.0
    azim_deg: Optional[float] = None  # None: look across the main spread of the characters
    focal_length: float = 1.0      # matplotlib's: larger is flatter, inf orthographic
    sheet_frames: int = 6           # PNG contact sheet
    sheet_columns: int = 3

    def __post_init__(self):
        def check(cond, name, msg):
            if not cond:
                raise ConfigError(f'{name}: {msg}')

        check(self.render_fps > 0 and math.isfinite(self.render_fps), 'render_fps',
              'must be a finite number > 0')
        check(self.colour in COLOUR_MODES, 'colour', f'must be one of {", ".join(COLOUR_MODES)}')
        check(self.virtual in VIRTUAL_MODES, 'virtual',
              f'must be one of {", ".join(VIRTUAL_MODES)}')
        check(self.trail_s >= 0 and math.isfinite(self.trail_s), 'trail_s',
              'must be a finite number >= 0')
        check(self.start_s >= 0 and math.isfinite(self.start_s), 'start_s',
              'must be a finite number >= 0')
        check(self.duration_s is None or self.duration_s > 0, 'duration_s',
              'must be > 0 or None')
        for name in ('width_px', 'height_px'):
            v = getattr(self, name)
            check(isinstance(v, int) and 64 <= v <= 4096 and v % 2 == 0, name,
                  'must be an even integer in [64, 4096]')
        check(isinstance(self.dpi, int) and 20 <= self.dpi <= 600, 'dpi',
              'must be an integer in [20, 600]')
        check(-90 <= self.elev_deg <= 90, 'elev_deg', 'must be in [-90, 90]')
        check(self.azim_deg is None or math.isfinite(self.azim_deg), 'azim_deg',
              'must be finite or None')
        check(self.focal_length > 0, 'focal_length', 'must be > 0 (inf: orthographic)')
        for name in ('sheet_frames', 'sheet_columns'):
            v = getattr(self, name)
            check(isinstance(v, int) and 1 <= v <= 64, name, 'must be an integer in [1, 64]')


@dataclass(frozen=True)
class RenderResult:
    """What ``render`` wrote."""

    path: Path
    frames: int                 # frames rendered (drawn tiles for a PNG sheet)
    size: Tuple[int, int]       # (width, height) of the output image / video, pixels
    seconds: float              # wall time of rendering and writing
    size_bytes: int             # file size


def character_colour(index: int) -> Tuple[float, float, float]:
    """Return the RGB colour (0..1) of character ``index`` in ``by_character`` mode."""
    rgb = _hex(PALETTE[index % len(PALETTE)])
    shade = 0.72 ** (index // len(PALETTE))
    return tuple(c * shade for c in rgb)


def frame_indices(seq: MotionSequence, render_fps: float, start_s: float = 0.0,
                  duration_s: Optional[float] = None) -> np.ndarray:
    """
    Return the source frames drawn at ``render_fps`` from ``start_s`` for ``duration_s``.

    The count is ``round(duration * render_fps)`` (at least one), where the duration is
    cut to what the sequence has after ``start_s``. Raises RenderError past the end.
    """
    total = seq.num_frames
    first = int(round(start_s * seq.fps))
    if first >= total:
        raise RenderError(f'start {start_s:g} s is past the end of the sequence '
                          f'({total / seq.fps:.2f} s)')
    available = (total - first) / seq.fps
    duration = available if duration_s is None else min(duration_s, available)
    count = max(1, int(round(duration * render_fps)))
    idx = first + np.round(np.arange(count) * (seq.fps / render_fps)).astype(np.int64)
    return np.minimum(idx, total - 1)


def character_styles(seq: MotionSequence, frame: int, colour: str = 'by_character',
                     virtual: str = 'ghost') -> List[Optional[Rgba]]:
    """Return the RGBA each character is drawn in at ``frame``; None: not drawn."""
    clip = seq.clip_of_frame(frame)
    active = seq.active[clip]
    count = seq.num_characters
    owner = list(range(count))
    if colour == 'by_group':
        owner = _group_owners(seq.partners[clip], active)
    styles: List[Optional[Rgba]] = []
    for i in range(count):
        if not active[i] or (seq.virtual[i] and virtual == 'hide'):
            styles.append(None)
        elif seq.virtual[i] and virtual == 'ghost':
            styles.append(_hex(GHOST_COLOUR) + (GHOST_ALPHA,))
        else:
            styles.append(character_colour(owner[i]) + (1.0,))
    return styles


def render(seq: MotionSequence, out, config: RenderConfig = RenderConfig(),
           captions: Captions = None, title: Optional[str] = None,
           progress: Optional[Callable[[int, int], None]] = None) -> RenderResult:
    """
    Render ``seq`` to ``out``; the suffix (.gif, .mp4, .png) picks the format.

    ``captions``: one string per source frame, or a function of the source frame.
    ``title``: first words of the title line (default: ``meta['take']`` or ``meta['name']``).
    ``progress(done, total)`` is called after each drawn frame.
    """
    out = Path(out)
    suffix = out.suffix.lower()
    if suffix not in FORMATS:
        raise RenderError(f'{out}: unknown output format {out.suffix!r} '
                          f'(use {", ".join(FORMATS)})')
    t0 = time.perf_counter()
    span = frame_indices(seq, config.render_fps, config.start_s, config.duration_s)
    frames = span
    if suffix == '.png':
        count = min(config.sheet_frames, span.size)
        pick = np.unique(np.round(np.linspace(0, span.size - 1, count)))
        frames = span[pick.astype(np.int64)]
    if title is None:
        title = str(seq.meta.get('take') or seq.meta.get('name') or '')
    # The camera frames the whole rendered range, whichever frames are drawn.
    scene = _Scene(seq, span, config, title)
    caption_of = _caption_function(captions, seq.num_frames)

    def images():
        for n, f in enumerate(frames):
            img = scene.draw(int(f), caption_of(int(f)))
            if progress is not None:
                progress(n + 1, frames.size)
            yield img

    try:
        if suffix == '.gif':
            _write_gif(out, images(), frames.size, config.render_fps, scene.palette)
            size = (scene.width, scene.height)
        elif suffix == '.mp4':
            _write_mp4(out, images(), config.render_fps)
            size = (scene.width, scene.height)
        else:
            sheet = _contact_sheet(list(images()), config.sheet_columns)
            _write_png(out, sheet)
            size = (sheet.shape[1], sheet.shape[0])
    finally:
        scene.close()
    return RenderResult(out, int(frames.size), size, time.perf_counter() - t0,
                        out.stat().st_size)


# --- drawing ---------------------------------------------------------------------------

class _Scene:
    """One figure with one set of artists per character, updated frame by frame."""

    def __init__(self, seq: MotionSequence, frames: np.ndarray, config: RenderConfig,
                 title: str):
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
        from mpl_toolkits.mplot3d import Axes3D  # noqa: F401  (registers '3d')
        from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection

        self.seq = seq
        self.config = config
        self.title = title
        self.width, self.height = config.width_px, config.height_px
        count = seq.num_characters
        clip_of = np.searchsorted(seq.clip_starts, np.arange(seq.num_frames), side='right') - 1
        self.active = seq.active[clip_of]                   # (T, C)
        self.styles = {int(f): character_styles(seq, int(f), config.colour, config.virtual)
                       for f in np.unique(frames)}
        drawn = np.zeros(count, bool)
        for st in self.styles.values():
            drawn |= np.array([s is not None for s in st])
        # Display coordinates x, -z, y: a proper rotation of the Y-up data to matplotlib's
        # Z-up (drawing only; ROS output goes through core.motion.frames.to_rep103).
        self.pos = np.stack([seq.positions[..., 0], -seq.positions[..., 2],
                             seq.positions[..., 1]], axis=-1)  # (C, T, 22, 3)

        self.fig = Figure(figsize=(self.width / config.dpi, self.height / config.dpi),
                          dpi=config.dpi, facecolor=BACKGROUND)
        self.canvas = FigureCanvasAgg(self.fig)
        ax = self.fig.add_axes((0.0, 0.0, 1.0, 1.0), projection='3d', computed_zorder=False)
        self.ax = ax
        ax.set_facecolor(BACKGROUND)
        ax.set_axis_off()
        if math.isinf(config.focal_length):
            ax.set_proj_type('ortho')
        else:
            ax.set_proj_type('persp', focal_length=config.focal_length)
        lo, hi, spacing, content = self._extent(frames, drawn)
        azim = config.azim_deg if config.azim_deg is not None else self._auto_azim(frames, drawn)
        ax.view_init(elev=config.elev_deg, azim=azim)
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_zlim(lo[2], hi[2])
        px_per_m = self._fit(lo, hi, content)
        e, a = math.radians(config.elev_deg), math.radians(azim)
        self.eye = np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])

        floor = [[(lo[0], lo[1], 0.0), (hi[0], lo[1], 0.0), (hi[0], hi[1], 0.0),
                  (lo[0], hi[1], 0.0)]]
        ax.add_collection3d(Poly3DCollection(floor, facecolor=FLOOR_COLOUR, edgecolor='none',
                                             zorder=0), autolim=False)
        # Grid lines at multiples of the spacing, and the floor's edges (replacing any line
        # closer than a fifth of the spacing to an edge).
        xs, ys = (np.arange(math.ceil(lo[k] / spacing) * spacing, hi[k], spacing)
                  for k in (0, 1))
        xs, ys = (v[(v - lo[k] > 0.2 * spacing) & (hi[k] - v > 0.2 * spacing)]
                  for k, v in ((0, xs), (1, ys)))
        grid = [[(x, lo[1], 0.0), (x, hi[1], 0.0)] for x in [lo[0], *xs, hi[0]]]
        grid += [[(lo[0], y, 0.0), (hi[0], y, 0.0)] for y in [lo[1], *ys, hi[1]]]
        ax.add_collection3d(Line3DCollection(grid, colors=GRID_COLOUR, linewidths=0.8,
                                             zorder=0.5), autolim=False)

        # Line widths and dot sizes from the framing: about 5 cm bones, 19 cm head.
        pt = 72.0 / config.dpi
        self.bone_lw = float(np.clip(0.05 * px_per_m, 2.0, 5.0)) * pt
        self.joint_ms = self.bone_lw * 1.25
        self.head_ms = float(np.clip(0.19 * px_per_m, 7.0, 16.0)) * pt

        chains = []
        for chain in KINEMATIC_CHAINS:
            chains += list(chain) + [-1]
        self.chain_idx = np.array(chains[:-1])
        self.joint_idx = np.array([j for j in range(22) if j != HEAD])
        self.bones, self.joints, self.heads = [], [], []
        for _ in range(count):
            self.bones.append(ax.plot([], [], [], lw=self.bone_lw, solid_capstyle='round',
                                      solid_joinstyle='round')[0])
            self.joints.append(ax.plot([], [], [], ls='none', marker='o', ms=self.joint_ms,
                                       mew=0)[0])
            self.heads.append(ax.plot([], [], [], ls='none', marker='o', ms=self.head_ms,
                                      mew=max(1.0, self.bone_lw * 0.45))[0])
        self.trails = None
        if config.trail_s > 0:
            self.trails = Line3DCollection([], linewidths=max(1.5, self.bone_lw * 0.7),
                                           capstyle='butt', zorder=1)
            ax.add_collection3d(self.trails, autolim=False)
        self.partner_line = None
        if config.partner_lines:
            self.partner_line = ax.plot([], [], [], lw=1.2, color=PARTNER_LINE_COLOUR,
                                        alpha=0.8, ls=(0, (4, 2)), zorder=2)[0]
        for art in list(ax.lines) + list(ax.collections):
            art.set_clip_on(False)              # the picture's edge is the only clip

        self.title_text = self.fig.text(0.02, 0.975, '', ha='left', va='top', fontsize=11,
                                        color=TEXT_COLOUR, family='DejaVu Sans Mono')
        self.caption_text = self.fig.text(0.5, 0.02, '', ha='center', va='bottom',
                                          fontsize=10, color=TEXT_COLOUR)
        self.fig.text(0.98, 0.02, f'grid {spacing:g} m', ha='right', va='bottom', fontsize=8,
                      color='#888888')
        if config.colour == 'by_character':
            shown = [i for i in range(count) if drawn[i]][:12]
            for row, i in enumerate(shown):
                st = next(s[i] for s in self.styles.values() if s[i] is not None)
                self.fig.text(0.98, 0.975 - 0.045 * row, seq.character_ids[i], ha='right',
                              va='top', fontsize=10, color=st[:3], alpha=max(st[3], 0.6),
                              fontweight='bold')
        self.palette = _gif_palette([s for st in self.styles.values() for s in st
                                     if s is not None])

    def _extent(self, frames, drawn):
        """Return floor/height limits (lo, hi), the grid spacing and the points to frame."""
        if frames.size > 1:
            span = np.arange(frames.min(), frames.max() + 1)
        else:
            span = frames
        sel = self.pos[:, span]                              # (C, F, 22, 3)
        mask = drawn[:, None] & self.active[span].T          # (C, F)
        pts = sel[mask].reshape(-1, 3)
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        if pts.size == 0:
            pts = np.array([[-1.0, -1.0, 0.0], [1.0, 1.0, 1.8]])
        lo_xy, hi_xy = pts[:, :2].min(0) - 0.3, pts[:, :2].max(0) + 0.3
        extent = float(np.max(hi_xy - lo_xy))
        spacing = 0.5 if extent <= 8 else (1.0 if extent <= 20 else 5.0)
        # At least a 2.5 m square so that a lone, still character is not blown up.
        centre = (lo_xy + hi_xy) / 2
        half = np.maximum((hi_xy - lo_xy) / 2, 1.25)
        lo_xy, hi_xy = centre - half, centre + half
        top = max(float(pts[:, 2].max()) + 0.1, 1.9)
        lo, hi = np.array([lo_xy[0], lo_xy[1], 0.0]), np.array([hi_xy[0], hi_xy[1], top])
        corners = np.array([[x, y, 0.0] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])])
        step = max(1, pts.shape[0] // 20000)
        return lo, hi, spacing, np.concatenate([corners, pts[::step]])

    def _fit(self, lo, hi, content) -> float:
        """Zoom and place the axes so that ``content`` fills the picture; return pixels/m."""
        from mpl_toolkits.mplot3d import proj3d
        ax, w, h = self.ax, self.width, self.height
        side = max(w, h) * 1.25
        # Target: the picture less a margin, below the title line.
        target = np.array([0.03 * w, 0.04 * h, 0.97 * w, 0.90 * h])
        centre = np.array([w / 2, h / 2])
        zoom = 1.0
        for _ in range(4):
            ax.set_box_aspect(hi - lo, zoom=zoom)
            ax.set_position(((centre[0] - side / 2) / w, (centre[1] - side / 2) / h,
                             side / w, side / h))
            ax.apply_aspect()
            x, y, _ = proj3d.proj_transform(content[:, 0], content[:, 1], content[:, 2],
                                            ax.get_proj())
            px = ax.transData.transform(np.column_stack([x, y]))
            box = np.concatenate([px.min(0), px.max(0)])
            scale = min((target[2] - target[0]) / (box[2] - box[0]),
                        (target[3] - target[1]) / (box[3] - box[1]))
            zoom *= scale
            mid = (box[:2] + box[2:]) / 2
            centre = centre + (target[:2] + target[2:]) / 2 - (centre + scale * (mid - centre))
        ax.set_box_aspect(hi - lo, zoom=zoom)
        ax.set_position(((centre[0] - side / 2) / w, (centre[1] - side / 2) / h,
                         side / w, side / h))
        ax.apply_aspect()
        # Pixels per metre: a vertical metre at the middle of the floor.
        mid = (lo + hi) / 2
        x, y, _ = proj3d.proj_transform(np.array([mid[0]] * 2), np.array([mid[1]] * 2),
                                        np.array([0.0, 1.0]), ax.get_proj())
        px = ax.transData.transform(np.column_stack([x, y]))
        return float(np.linalg.norm(px[1] - px[0]))

    def _auto_azim(self, frames, drawn) -> float:
        """
        Return the azimuth looking across the main horizontal spread of the pelvises.

        Of the two sides, the one that most characters face (on a tie: the first drawn
        character), turned 25 degrees so that the depth between characters shows.
        """
        mask = drawn[:, None] & self.active[frames].T        # (C, F)
        sel = self.pos[:, frames][..., :2]                   # (C, F, 22, 2)
        pelvis = sel[:, :, PELVIS]
        # Forward (plot xy) = left x up, with left = left hip - right hip.
        left = sel[:, :, L_HIP] - sel[:, :, R_HIP]
        forward = np.stack([left[..., 1], -left[..., 0]], axis=-1)   # (C, F, 2)
        good = mask & np.all(np.isfinite(pelvis), -1) & np.all(np.isfinite(forward), -1)
        if good.sum() < 2:
            return -65.0
        # Pelvis spread of each frame about that frame's centre, pooled over frames.
        offsets = []
        for k in range(frames.size):
            p = pelvis[good[:, k], k]
            if p.shape[0] > 1:
                offsets.append(p - p.mean(0))
        d = np.concatenate(offsets) if offsets else pelvis[good] - pelvis[good].mean(0)
        w, v = np.linalg.eigh(d.T @ d / max(d.shape[0], 1))
        if w[1] < 1e-6 or w[0] > 0.8 * w[1]:
            base = np.array([0.0, -1.0])                     # from data +z
        else:
            base = np.array([-v[1, 1], v[0, 1]])             # across the main spread
        score = float(np.sum(forward[good] @ base))
        scale = float(np.sum(np.linalg.norm(forward[good], axis=-1)))
        if abs(score) < 0.1 * scale:
            first = int(np.argmax(good.any(axis=1)))
            score = float(np.sum(forward[first][good[first]] @ base))
        if score < 0:
            base = -base
        return float(math.degrees(math.atan2(base[1], base[0]))) + 25.0

    def draw(self, frame: int, caption: str) -> np.ndarray:
        """Draw one source frame and return it as an (H, W, 3) uint8 image."""
        seq = self.seq
        styles = self.styles[frame]
        pos = self.pos[:, frame]                             # (C, 22, 3)
        depth = pos[:, PELVIS] @ self.eye
        order = np.argsort(np.where(np.isfinite(depth), depth, -np.inf))
        for rank, i in enumerate(order):
            st = styles[i]
            arts = (self.bones[i], self.joints[i], self.heads[i])
            if st is None:
                for art in arts:
                    art.set_visible(False)
                continue
            p = pos[i]
            chain = np.where(self.chain_idx[:, None] >= 0, p[self.chain_idx], np.nan)
            joints = p[self.joint_idx]
            rgb, alpha = st[:3], st[3]
            dark = tuple(c * 0.6 for c in rgb)
            for art, pts in zip(arts, (chain, joints, p[[HEAD]])):
                art.set_visible(True)
                art.set_data_3d(pts[:, 0], pts[:, 1], pts[:, 2])
                art.set_alpha(alpha)
                art.set_zorder(10 + 3 * rank + (0 if art is arts[0] else 1))
            self.bones[i].set_color(rgb)
            self.joints[i].set_color(dark)
            self.heads[i].set_color(rgb)
            self.heads[i].set_markeredgecolor(dark)
            self.heads[i].set_zorder(10 + 3 * rank + 2)
        if self.trails is not None:
            self._update_trails(frame, styles)
        if self.partner_line is not None:
            self._update_partner_lines(frame, styles)
        name = f'{self.title}   ' if self.title else ''
        self.title_text.set_text(f'{name}t = {frame / seq.fps:6.2f} s   frame {frame}')
        self.caption_text.set_text(caption or '')
        self.canvas.draw()
        return np.asarray(self.canvas.buffer_rgba())[..., :3].copy()

    def _update_trails(self, frame: int, styles) -> None:
        seq = self.seq
        first = max(0, frame - int(round(self.config.trail_s * seq.fps)))
        step = max(1, int(round(seq.fps / 30.0)))
        idx = np.arange(first, frame + 1, step)
        segments, colours = [], []
        if idx.size >= 2:
            fade = np.linspace(0.0, 0.85, idx.size - 1)
            for i, st in enumerate(styles):
                if st is None:
                    continue
                track = self.pos[i, idx, PELVIS].copy()
                track[:, 2] = 0.004
                track[~self.active[idx, i]] = np.nan
                good = np.all(np.isfinite(track[:-1]), 1) & np.all(np.isfinite(track[1:]), 1)
                segs = np.stack([track[:-1], track[1:]], axis=1)[good]
                segments.extend(segs)
                colours.extend((*st[:3], a * st[3]) for a in fade[good])
        self.trails.set_segments(segments)
        self.trails.set_color(colours if colours else 'none')

    def _update_partner_lines(self, frame: int, styles) -> None:
        partners = self.seq.partners[self.seq.clip_of_frame(frame)]
        pts = []
        for i, j in enumerate(partners):
            if 0 <= j < len(styles) and i < j and styles[i] is not None and styles[j]:
                pts += [self.pos[i, frame, PELVIS], self.pos[j, frame, PELVIS],
                        np.full(3, np.nan)]
        pts = np.array(pts).reshape(-1, 3)
        self.partner_line.set_data_3d(pts[:, 0], pts[:, 1], pts[:, 2])

    def close(self) -> None:
        """Drop the figure."""
        self.fig.clear()


def _group_owners(partners: np.ndarray, active: np.ndarray) -> List[int]:
    """Return, per character, the lowest index of its partner group (itself if unpaired)."""
    count = partners.shape[0]
    root = list(range(count))

    def find(i):
        while root[i] != i:
            root[i] = root[root[i]]
            i = root[i]
        return i

    for i, j in enumerate(partners):
        if 0 <= j < count and active[i] and active[j]:
            a, b = find(i), find(int(j))
            root[max(a, b)] = min(a, b)
    return [find(i) for i in range(count)]


def _caption_function(captions: Captions, frames: int) -> Callable[[int], str]:
    if captions is None:
        return lambda f: ''
    if callable(captions):
        return lambda f: str(captions(f) or '')
    if len(captions) != frames:
        raise RenderError(f'captions: need one per source frame ({frames}), '
                          f'got {len(captions)}')
    return lambda f: str(captions[f])


def _hex(colour: str) -> Tuple[float, float, float]:
    colour = colour.lstrip('#')
    return tuple(int(colour[k:k + 2], 16) / 255.0 for k in (0, 2, 4))


# --- writing ---------------------------------------------------------------------------

def _gif_palette(styles: Sequence[Rgba]) -> np.ndarray:
    """
    Build one GIF palette (N <= 256, 3) uint8 from the colours the renderer draws.

    Each drawn colour and its darker joint shade, blended over the background and the floor
    at a few coverages (anti-aliased edges, fading trails, ghosts), plus a grey ramp.
    """
    base = [_hex(BACKGROUND), _hex(FLOOR_COLOUR)]
    colours = sorted({tuple(s[:3]) for s in styles})
    greys = [np.full(3, g) for g in np.linspace(0.0, 1.0, 40)]
    levels = int(np.clip((256 - 48) // max(4 * len(colours), 1), 2, 12))
    entries = []
    for rgb in colours:
        for shade in (1.0, 0.6):
            c = np.array(rgb) * shade
            for under in base:
                for t in np.linspace(1.0, 0.1, levels):
                    entries.append(t * c + (1 - t) * np.array(under))
    fixed = [np.array(_hex(c)) for c in (BACKGROUND, FLOOR_COLOUR, GRID_COLOUR, TEXT_COLOUR,
                                         PARTNER_LINE_COLOUR, GHOST_COLOUR)]
    pal = np.round(np.array(fixed + greys + entries) * 255).astype(np.uint8)
    _, first = np.unique(pal, axis=0, return_index=True)
    pal = pal[np.sort(first)]
    return pal[:256]


def _quantize(image: np.ndarray, palette) -> np.ndarray:
    """Map an RGB image to palette indices (H, W) uint8, nearest colour, no dithering."""
    from PIL import Image
    img = Image.fromarray(image)
    return np.asarray(img.quantize(palette=palette, dither=Image.Dither.NONE))


def _write_gif(out: Path, images, count: int, fps: float, palette: np.ndarray) -> None:
    """
    Write indexed frames with one palette, looping, through imageio's pillow plugin.

    GIF delays are whole 1/100 s: per-frame delays alternate (15 fps: 70, 70, 60 ms, ...)
    so that the animation keeps the real frame rate.
    """
    import imageio.v3 as iio
    from PIL import Image
    pal_img = Image.new('P', (1, 1))
    flat = palette.reshape(-1).tolist()
    pal_img.putpalette(flat + flat[-3:] * (256 - palette.shape[0]))
    pal_bytes = bytes(palette.reshape(-1))
    centis = np.diff(np.round(np.arange(count + 1) * 100.0 / fps))
    durations = [int(max(c, 1) * 10) for c in centis]
    with iio.imopen(out, 'w', plugin='pillow', extension='.gif') as f:
        for img in images:
            f.write(_quantize(img, pal_img), palette=pal_bytes, duration=durations, loop=0)


def _write_mp4(out: Path, images, fps: float) -> None:
    try:
        import imageio_ffmpeg  # noqa: F401
    except ImportError:
        raise RenderError('MP4 output needs imageio-ffmpeg (pip install imageio-ffmpeg)') \
            from None
    import imageio.v2 as iio2
    writer = iio2.get_writer(out, format='FFMPEG', mode='I', fps=fps, codec='libx264',
                             quality=7, pixelformat='yuv420p', macro_block_size=2,
                             ffmpeg_log_level='error')
    try:
        for img in images:
            writer.append_data(img)
    finally:
        writer.close()


def _write_png(out: Path, image: np.ndarray) -> None:
    import imageio.v3 as iio
    iio.imwrite(out, image, extension='.png')


def _contact_sheet(tiles: List[np.ndarray], columns: int) -> np.ndarray:
    """Tile equally sized images in rows of ``columns`` (one row if fewer), white filled."""
    if len(tiles) == 1:
        return tiles[0]
    columns = min(columns, len(tiles))
    rows = -(-len(tiles) // columns)
    h, w = tiles[0].shape[:2]
    sheet = np.full((rows * h, columns * w, 3), 255, np.uint8)
    for k, tile in enumerate(tiles):
        r, c = divmod(k, columns)
        sheet[r * h:(r + 1) * h, c * w:(c + 1) * w] = tile
        if c:
            sheet[r * h:(r + 1) * h, c * w] = 200       # thin separators
        if r:
            sheet[r * h, c * w:(c + 1) * w] = 200
    return sheet
