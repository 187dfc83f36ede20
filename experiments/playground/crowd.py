"""The playground's crowd: ``--crowd N`` characters walking circles beside the scene,
stepped by a program of their own (:class:`~experiments.playground.program.Program`)
in a thread of their own, up to ``lag`` frames ahead of the driven characters.

The crowd answers to no input, so nothing it shows has to wait for a page: its frames
are computed ahead, and a frame the machine is slow to step (a busy neighbour core, a
garbage collection) is absorbed by the frames already computed, instead of making the
driven characters' frame late. The crowd sees the scene's objects (the box, the doors)
as the driven characters left them ``lag + 1`` frames before its own frame, so the
frames are the same however the thread is scheduled; it is pushed by the objects and
does not push them (the objects are the driven characters').
"""

from __future__ import annotations

import math
import threading

import numpy as np

from experiments.playground.program import Program, objects_of, pack_controls
from pfnn_jax import scene

LAG = 6  # frames the crowd may be computed ahead of the driven characters (0.1 s at 60 fps)
SPEED = 0.6  # the crowd's stick: 60% of a walk


def paths(n: int) -> list[tuple[float, float]]:
    """(radius cm, start angle) of each crowd character's circle: 1.5 to 3.3 m."""
    return [(150.0 + 60.0 * (k % 4), 2 * math.pi * k / max(n, 1)) for k in range(n)]


def starts(n: int, centre) -> np.ndarray:
    """(n, 3) the crowd's start positions, cm, on their circles around ``centre`` (x, z)."""
    ring = [(centre[0] + r * math.sin(a), 0.0, centre[1] + r * math.cos(a)) for r, a in paths(n)]
    return np.asarray(ring, np.float32).reshape(-1, 3)


def headings(root: np.ndarray, centre, radius: np.ndarray) -> np.ndarray:
    """(n, 2) the (x, z) direction each crowd character walks: along its circle around
    ``centre``, and back onto it (``radius`` (n, 1) cm) when off it; ``root`` (n, 3) cm."""
    d = root[:, [0, 2]] - np.asarray(centre, np.float64)
    r = np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-3)
    tangent = np.stack([d[:, 1], -d[:, 0]], 1) / r
    heading = tangent + 0.01 * (radius - r) * d / r
    return heading / np.linalg.norm(heading, axis=1, keepdims=True)


def one_hot(which: list[int], n_styles: int) -> np.ndarray:
    """(len(which), S) float32 rows, 1 at each style index (S = 0: no columns)."""
    return np.eye(n_styles, dtype=np.float32)[which] if n_styles else np.zeros((len(which), 0), np.float32)


def styles(n: int, n_styles: int) -> np.ndarray:
    """(n, S) one-hot: the crowd walks every style of the network in turn."""
    return one_hot([k % max(n_styles, 1) for k in range(n)], n_styles)


def controls(root: np.ndarray, centre, radius: np.ndarray, n_styles: int) -> tuple:
    """(move, camera, run, strafe, crouch, responsive, styles) of the crowd: walk at
    :data:`SPEED` along the circles (the camera is the heading)."""
    n = len(root)
    h = headings(root, centre, radius)
    move = np.tile(np.float32([0.0, SPEED]), (n, 1))
    cam = np.stack([h[:, 0], np.zeros(n), h[:, 1]], 1).astype(np.float32)
    zero = np.zeros(n, np.float32)
    return move, cam, zero, zero, zero, zero, styles(n, n_styles)


class Crowd:
    """``Crowd(cspec, terrain, objects, n, centre, lag=LAG)``: ``n`` characters around
    ``centre`` (x, z cm) in the scene of ``objects``. Each frame of the world calls
    :meth:`players_done` with the driven characters' state after their frame ``p``, then
    :meth:`take` ``(p)`` for the crowd's frame ``p`` ((outputs, bad) as
    :meth:`Program.advance` returns them). The thread starts at the first ``take``;
    :meth:`close` stops it."""

    def __init__(self, cspec, terrain, objects, n: int, centre, *, lag: int = LAG):
        if lag < 0:
            raise ValueError(f"lag must be 0 or more, got {lag}")
        self.n, self.lag, self.centre = n, lag, np.asarray(centre, np.float64)
        self.radius = np.array([r for r, _ in paths(n)], np.float64).reshape(-1, 1)
        settings = scene.SceneSettings(unroll_characters=0, interacting=0, layer_tiers=())
        self.program = Program(cspec, terrain, objects, [], starts(n, self.centre), settings)
        self.starts = self.program.starts
        self.root = self.starts.copy()
        self.last_gpos = np.broadcast_to(self.starts[:, None, :], (n, cspec.rig.n_joints, 3)).copy()
        self.resets = 0  # crowd characters reset (their pose stopped being finite)
        self.waits = 0  # frames the world had to wait for (the thread fell behind)
        self._initial = objects_of(self.program.fresh)
        self._objects: dict[int, dict] = {}  # the driven characters' objects after their frame p
        self._done = -1  # the driven characters' newest frame
        self._frames: dict[int, tuple] = {}  # the crowd's frames computed and not yet taken
        self._cond = threading.Condition()
        self._thread = None
        self._closed = False
        self._error = None

    def players_done(self, p: int, state) -> None:
        """The driven characters' frame ``p`` is done; ``state`` is their scene state after it."""
        with self._cond:
            self._objects[p] = objects_of(state)
            self._done = p
            self._cond.notify_all()

    def take(self, p: int) -> tuple:
        """The crowd's frame ``p`` (waits for it while the thread computes it)."""
        with self._cond:
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name="crowd", daemon=True)
                self._thread.start()
            if p not in self._frames and self._error is None:
                self.waits += p > 0  # the first frame waits for the compile
                self._cond.wait_for(lambda: p in self._frames or self._error is not None or self._closed)
            if self._error is not None:
                raise RuntimeError(f"the crowd's step failed: {self._error}") from self._error
            if p not in self._frames:
                raise RuntimeError("the crowd is closed")
            self._cond.notify_all()
            return self._frames.pop(p)

    def ahead(self) -> int:
        """Frames computed and not yet taken."""
        with self._cond:
            return len(self._frames)

    def close(self, timeout: float = 5.0) -> None:
        """Stop the thread (it finishes the frame it is stepping)."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        if self._thread is not None:
            self._thread.join(timeout)

    def _run(self) -> None:
        k = 0
        try:
            while True:
                seen = k - 1 - self.lag  # the driven characters' frame whose objects frame k sees
                with self._cond:
                    self._cond.wait_for(lambda seen=seen: self._closed or seen <= self._done)
                    if self._closed:
                        return
                    objs = self._objects.pop(seen, None) if seen >= 0 else self._initial
                    for old in [q for q in self._objects if q < seen]:
                        del self._objects[old]
                self._step(objs)
                with self._cond:
                    self._frames[k] = self._last
                    self._cond.notify_all()
                k += 1
        except Exception as e:  # handed to the world's next take(), never lost in the thread
            with self._cond:
                self._error = e
                self._cond.notify_all()

    def _step(self, objs: dict) -> None:
        c = controls(self.root, self.centre, self.radius, self.program.n_styles)
        done = np.ones((self.n, 0), np.float32)
        self.program.set_objects(objs)
        out, bad = self.program.advance(pack_controls(*c, done), self.last_gpos)
        self.resets += int(bad.sum())
        self.last_gpos = np.array(out["gpos"])
        self.root = np.where(bad[:, None], self.starts, out["root_now"])
        self._last = (out, bad)
