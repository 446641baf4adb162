"""A time-indexed buffer of joint states, merged by joint name across publishers, bounded in memory.

Each joint has its own sorted series of (stamp, position) samples, so messages that carry
different subsets of the joints (one per controller) merge naturally.  A contact whose
message carries no joint readings takes the configuration at its stamp, interpolated
linearly between the two bracketing samples of each joint; it is rejected when a joint
has no bracket with both samples within the time tolerance of the stamp.

Memory is bounded twice: at most ``maxlen`` samples per joint (the oldest dropped first)
and at most ``max_joints`` joint names (the name updated least recently is forgotten
first, so a flood of new names cannot grow the buffer nor push out the joints that are
being published).  Samples live in ``array('d')`` (16 bytes a sample with its stamp); the
dropped head of a series is freed in slices of ``slack = max(16, maxlen // 4)``, so the
buffer holds at most ``max_joints * (maxlen + slack) * 16`` bytes of samples
(:meth:`JointBuffer.capacity_bytes`).
"""

import bisect
import math
from array import array
from collections import OrderedDict
from collections.abc import Sequence

import numpy as np

from ..problems.contacts import Rejected, Rejection, check_readings

NO_BRACKET = Rejection.NO_JOINT_STATE_BRACKET


class _Series:
    """Sorted samples of one joint: ``t[start:]``, ``q[start:]`` (8-byte floats; the head is dropped in slices)."""

    __slots__ = ("t", "q", "start")

    def __init__(self) -> None:
        self.t = array("d")
        self.q = array("d")
        self.start = 0

    def __len__(self) -> int:
        return len(self.t) - self.start

    def insert(self, stamp: float, value: float, maxlen: int, slack: int) -> None:
        t = self.t
        if len(t) == self.start or stamp >= t[-1]:
            t.append(stamp)
            self.q.append(value)
        else:
            # out of order (another publisher, or a replay): insert in place
            i = bisect.bisect_right(t, stamp, self.start)
            t.insert(i, stamp)
            self.q.insert(i, value)
        self.trim(maxlen, slack)

    def trim(self, maxlen: int, slack: int) -> None:
        """Keep the newest ``maxlen`` samples visible; free the hidden head once it exceeds ``slack``."""
        if len(self.t) - self.start > maxlen:
            self.start = len(self.t) - maxlen
        if self.start > slack:
            del self.t[:self.start]
            del self.q[:self.start]
            self.start = 0


class JointBuffer:
    """Per-joint time series with bracketing interpolation, at most ``max_joints`` joints.

    Parameters
    ----------
    maxlen : int
        Samples kept per joint (>= 2); the oldest are dropped first.
    max_joints : int
        Joint names kept (>= 1); the least recently updated is forgotten first, and a
        message naming more joints than this is refused (``too_many_joints``).
    """

    def __init__(self, maxlen: int = 2000, max_joints: int = 256) -> None:
        self._series: OrderedDict[str, _Series] = OrderedDict()
        self.maxlen = 2
        self.max_joints = 1
        self.resize(maxlen)
        self.set_max_joints(max_joints)
        self.count = 0
        self.evicted = 0                 # joint names forgotten to respect max_joints

    @property
    def _slack(self) -> int:
        return max(16, self.maxlen // 4)

    def resize(self, maxlen: int) -> None:
        """Change the samples kept per joint, keeping the newest."""
        if int(maxlen) < 2:
            raise ValueError("joint state buffer length must be >= 2")
        self.maxlen = int(maxlen)
        for s in self._series.values():
            s.trim(self.maxlen, self._slack)

    def set_max_joints(self, max_joints: int) -> None:
        """Change how many joint names are kept, forgetting the least recently updated ones."""
        if int(max_joints) < 1:
            raise ValueError("max_joints must be >= 1")
        self.max_joints = int(max_joints)
        self._evict()

    def _evict(self) -> None:
        while len(self._series) > self.max_joints:
            self._series.popitem(last=False)
            self.evicted += 1

    @property
    def n_joints(self) -> int:
        """Joint names held now."""
        return len(self._series)

    def capacity_bytes(self) -> int:
        """Return the most bytes the samples can take (``max_joints * (maxlen + slack) * 16``)."""
        return self.max_joints * (self.maxlen + self._slack) * 16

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
        if len(names) > self.max_joints:
            return Rejected(Rejection.TOO_MANY_JOINTS, f"{len(names)} joint names in one message; the buffer keeps "
                                                       f"at most max_joints={self.max_joints}")
        bad = check_readings(names, positions)
        if bad is not None:
            return bad
        if not math.isfinite(stamp):
            return Rejected(Rejection.NON_FINITE, "non-finite stamp")
        series, maxlen, slack, stamp = self._series, self.maxlen, self._slack, float(stamp)
        for n, v in zip(names, positions):
            s = series.get(n)
            if s is None:
                s = series[n] = _Series()
            else:
                series.move_to_end(n)
            s.insert(stamp, float(v), maxlen, slack)
        self._evict()
        self.count += 1
        return None

    def latest_stamp(self, names: Sequence[str]) -> float | None:
        """Return the oldest of the newest stamps of ``names`` (None if a joint was never seen)."""
        out = None
        for n in names:
            s = self._series.get(n)
            if s is None or not len(s):
                return None
            last = s.t[-1]
            out = last if out is None else min(out, last)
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
        s = self._series.get(n)
        if s is None or not len(s):
            return Rejected(NO_BRACKET, f"no joint state received for {n!r}")
        tl, ql, lo = s.t, s.q, s.start
        if stamp < tl[lo]:
            return Rejected(Rejection.OUTSIDE_BUFFER,
                            f"stamp {stamp:.6f} is older than the joint-state buffer (oldest {tl[lo]:.6f})")
        i = bisect.bisect_left(tl, stamp, lo)
        if i < len(tl) and tl[i] == stamp:
            return ql[i]
        if i >= len(tl):
            return Rejected(NO_BRACKET, f"no joint state for {n!r} after the stamp yet (newest {tl[-1]:.6f})")
        t0, t1 = tl[i - 1], tl[i]
        if stamp - t0 > tolerance or t1 - stamp > tolerance:
            return Rejected(NO_BRACKET, f"no joint states for {n!r} within {tolerance:g} s of the stamp "
                                        f"(bracket {t0:.6f} .. {t1:.6f})")
        q0, q1 = ql[i - 1], ql[i]
        return q0 + (q1 - q0) * (stamp - t0) / (t1 - t0)

    def clear(self) -> None:
        """Forget every sample."""
        self._series.clear()
