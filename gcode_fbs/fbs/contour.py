"""Contour rows on a Cartesian machine: x, then y, each window weighted by the path's direction (issue 16).

The H-frame's decoupled contour split (:func:`.hframe.weighted.contour_rows`) with no racking:
the error ``e = (e_x, e_y)`` of a sample is weighed as ``e^T (n n^T + w_t t t^T) e`` (``t``, ``n``
the planned motion's unit tangent and normal, ``w_t`` the along-path weight: an error along the
path moves the nozzle along the line it draws, which a contour error does not count).  The x
solve sees its error at the Schur complement ``w_t / Q_yy``; once x is committed, y's target
moves by ``c e_x`` (``c = -Q_xy / Q_yy``, ``e_x`` the x error the committed x command leaves on
the nominal ``Gxx``), so on a diagonal y lags with x instead of leaving the path; y's rows weigh
``Q_yy``.  Each axis keeps its own multi-model (robust) window solver and effort bound; a window
is one weighted least squares (:class:`.hframe.weighted.WeightedAxisStream`), not the unrolled
recursion, so this runs at tens of times real time, not thousands.

``push(x_dev, y_dev, x_abs)`` returns ``(x_cmd_dev, y_cmd_dev)`` of equal length, as
:class:`.hframe.racking.DecoupledRackingStream` does (``x_abs`` unused: no lever).
"""

from __future__ import annotations

import numpy as np

from ..dynamics.kernels import lfilter
from .core.lti import LtiWindowSolver
from .hframe.racking import DecoupledRackingStream
from .hframe.weighted import WeightedAxisStream, contour_rows, loop_solver


class ContourXYStream:
    """Streaming x-then-y FBS with contour rows (module docstring).

    Parameters
    ----------
    x_solver, y_solver : LtiWindowSolver
        The axes' window solvers (nominal or multi-model).
    gxx_ba : tuple (b, a)
        The nominal x model, predicting the x error y's target follows.
    bounds : tuple (x bound, y bound) or None
        The axes' :class:`~.core.effort.AxisBound` (each window solved under it, then the effort
        ladder); None: unbounded.
    dt_s : float
        Sample period (the bounds' rates).
    tangent_weight : float
        ``w_t``, the along-path error's weight (no slow-speed ramp: measured better without one).
    """

    def __init__(self, x_solver: LtiWindowSolver, y_solver: LtiWindowSolver, gxx_ba, bounds=None,
                 dt_s: float = 1e-3, tangent_weight: float = 0.02):
        from .core.effort import LADDER  # noqa: PLC0415

        # the H-frame streams' effort tuple (their belt logs unused: each axis has its own bound)
        effort = None if bounds is None else (LADDER, bounds[0], bounds[1], None, None, float(dt_s))
        self.effort = effort
        self.tangent_weight = float(tangent_weight)
        limiter = DecoupledRackingStream._limiter
        xs, ys = loop_solver(x_solver), loop_solver(y_solver)
        self._xs = WeightedAxisStream(xs, effort=limiter(xs, effort, "x"))
        self._ys = WeightedAxisStream(ys, effort=limiter(ys, effort, "y"))
        self._gxx = tuple(np.atleast_1d(np.asarray(v, float)) for v in gxx_ba)
        self._gxx_zi = np.zeros(max(v.size for v in self._gxx) - 1)
        self._last_xy: tuple[float, float] | None = None
        # per sample pushed, until x commits it: desired y, x; y's row weight; the contour shift c
        self._pending = np.zeros((0, 4))
        self._x_out = np.zeros(0)  # x commands not yet returned (y lags behind)

    @property
    def latency(self) -> int:
        return self._xs.latency + self._ys.latency

    def _feed_y(self, cx: np.ndarray) -> np.ndarray:
        k = cx.size
        if k == 0:
            return np.zeros(0)
        y_d, x_d, wy, c = self._pending[:k].T
        self._pending = self._pending[k:]
        x_out, self._gxx_zi = lfilter(self._gxx[0], self._gxx[1], cx, zi=self._gxx_zi)
        target = y_d + c * (x_out - x_d)  # y's best error given x's: the target moved by c e_x
        self._x_out = np.concatenate([self._x_out, cx])
        cols = [target, wy] if self.effort is None else [target, y_d, wy]
        return self._ys.push(np.column_stack(cols))

    def _pop(self, cy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        k = cy.size
        cx, self._x_out = self._x_out[:k], self._x_out[k:]
        return cx, cy

    def push(self, x_dev: np.ndarray, y_dev: np.ndarray, x_abs: np.ndarray | None = None
             ) -> tuple[np.ndarray, np.ndarray]:
        x_dev = np.asarray(x_dev, float)
        y_dev = np.asarray(y_dev, float)
        if x_dev.size == 0:
            return np.zeros(0), np.zeros(0)
        prev = self._last_xy if self._last_xy is not None else (x_dev[0], y_dev[0])
        dx = np.diff(np.concatenate([[prev[0]], x_dev]))
        dy = np.diff(np.concatenate([[prev[1]], y_dev]))
        self._last_xy = (float(x_dev[-1]), float(y_dev[-1]))
        wx, wy, c = contour_rows(dx, dy, self.tangent_weight, 0.0)
        self._pending = np.concatenate([self._pending, np.column_stack([y_dev, x_dev, wy, c])])
        cols = [x_dev, wx] if self.effort is None else [x_dev, x_dev, wx]
        return self._pop(self._feed_y(self._xs.push(np.column_stack(cols))))

    def finish(self) -> tuple[np.ndarray, np.ndarray]:
        y_final = self._pending[-1, 0] if self._pending.size else 0.0
        cy = [self._feed_y(self._xs.finish())]
        n_tail = self._ys.latency + 2 * self._ys.solver.settings.knot_spacing
        tail = [np.full(n_tail, y_final)] + ([] if self.effort is None else [np.full(n_tail, y_final)])
        cy.append(self._ys.finish(tail=np.column_stack(tail + [np.ones(n_tail)])))  # past the end: at rest
        return self._pop(np.concatenate(cy))
