"""A time-indexed buffer of joint states, merged by joint name across publishers.

Each joint has its own ring of (stamp, position) samples, so messages that carry
different subsets of the joints (one per controller) merge naturally.  A contact whose
message carries no joint readings takes the configuration at its stamp, interpolated
linearly between the two bracketing samples of each joint; it is rejected when a joint
has no bracket with both samples within the time tolerance of the stamp.
"""

import bisect
import math
from collections import deque
from collections.abc import Sequence

import numpy as np

from ..problems.contacts import Rejected, Rejection, check_readings

NO_BRACKET = Rejection.NO_JOINT_STATE_BRACKET


class JointBuffer:
    """Per-joint time series with bracketing interpolation.

    Parameters
    ----------
    maxlen : int
        Samples kept per joint (>= 2); the oldest are dropped first.
    """

    def __init__(self, maxlen: int = 2000) -> None:
        if int(maxlen) < 2:
            raise ValueError("joint state buffer length must be >= 2")
        self.maxlen = int(maxlen)
        self._t: dict[str, deque[float]] = {}
        self._q: dict[str, deque[float]] = {}
        self.count = 0

    def resize(self, maxlen: int) -> None:
        """Change the ring length, keeping the newest samples."""
        if int(maxlen) < 2:
            raise ValueError("joint state buffer length must be >= 2")
        self.maxlen = int(maxlen)
        for name in list(self._t):
            self._t[name] = deque(list(self._t[name])[-self.maxlen:], maxlen=self.maxlen)
            self._q[name] = deque(list(self._q[name])[-self.maxlen:], maxlen=self.maxlen)

    def add(self, names: Sequence[str], positions: Sequence[float], stamp: float) -> Rejected | None:
        """Insert one message's samples.

        Parameters
        ----------
        names : sequence of str
        positions : sequence of float, shape (len(names),)
        stamp : float
            Seconds; messages may arrive out of order (several publishers, a replay).

        Returns
        -------
        Rejected or None
            None when the samples were stored.
        """
        bad = check_readings(names, positions)
        if bad is not None:
            return bad
        if not math.isfinite(stamp):
            return Rejected(Rejection.NON_FINITE, "non-finite stamp")
        for n, v in zip(names, np.asarray(positions, dtype=float)):
            self._insert(n, float(stamp), float(v))
        self.count += 1
        return None

    def _insert(self, name: str, stamp: float, value: float) -> None:
        ts = self._t.setdefault(name, deque(maxlen=self.maxlen))
        qs = self._q.setdefault(name, deque(maxlen=self.maxlen))
        if ts and stamp < ts[-1]:
            # out of order (another publisher, or a replay): insert in place
            i = bisect.bisect_right(list(ts), stamp)
            tl, ql = list(ts), list(qs)
            tl.insert(i, stamp)
            ql.insert(i, value)
            ts.clear()
            qs.clear()
            ts.extend(tl[-self.maxlen:])
            qs.extend(ql[-self.maxlen:])
        else:
            ts.append(stamp)
            qs.append(value)

    def latest_stamp(self, names: Sequence[str]) -> float | None:
        """Return the oldest of the newest stamps of ``names`` (None if a joint was never seen)."""
        out = None
        for n in names:
            ts = self._t.get(n)
            if not ts:
                return None
            out = ts[-1] if out is None else min(out, ts[-1])
        return out

    def at(self, names: Sequence[str], stamp: float, tolerance: float) -> tuple[np.ndarray | None, Rejected | None]:
        """Interpolate the joints ``names`` at ``stamp``.

        Parameters
        ----------
        names : sequence of str
        stamp : float
            Seconds.
        tolerance : float
            Both bracketing samples of each joint must lie within this of ``stamp`` (s).

        Returns
        -------
        positions : ndarray, shape (len(names),), or None
        rejected : Rejected or None
            Why there is no configuration (outside the buffer, no bracket within tolerance).
        """
        out = []
        for n in names:
            v = self._at_one(n, stamp, tolerance)
            if isinstance(v, Rejected):
                return None, v
            out.append(v)
        return np.array(out), None

    def _at_one(self, n: str, stamp: float, tolerance: float) -> float | Rejected:
        ts = self._t.get(n)
        if not ts:
            return Rejected(NO_BRACKET, f"no joint state received for {n!r}")
        tl = list(ts)
        if stamp < tl[0]:
            return Rejected(Rejection.OUTSIDE_BUFFER,
                            f"stamp {stamp:.6f} is older than the joint-state buffer (oldest {tl[0]:.6f})")
        i = bisect.bisect_left(tl, stamp)
        if i < len(tl) and tl[i] == stamp:
            return self._q[n][i]
        if i >= len(tl):
            return Rejected(NO_BRACKET, f"no joint state for {n!r} after the stamp yet (newest {tl[-1]:.6f})")
        t0, t1 = tl[i - 1], tl[i]
        if stamp - t0 > tolerance or t1 - stamp > tolerance:
            return Rejected(NO_BRACKET, f"no joint states for {n!r} within {tolerance:g} s of the stamp "
                                        f"(bracket {t0:.6f} .. {t1:.6f})")
        q0, q1 = self._q[n][i - 1], self._q[n][i]
        return q0 + (q1 - q0) * (stamp - t0) / (t1 - t0)

    def clear(self) -> None:
        """Forget every sample."""
        self._t.clear()
        self._q.clear()
