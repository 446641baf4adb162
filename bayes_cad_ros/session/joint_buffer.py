"""A time-indexed buffer of joint states, merged by joint name across publishers.

Each joint has its own ring of (stamp, position) samples, so messages that carry
different subsets of the joints (one per controller) merge naturally.  A contact whose
message carries no joint readings takes the configuration at its stamp, interpolated
linearly between the two bracketing samples of each joint; it is rejected when a joint
has no bracket with both samples within the time tolerance of the stamp.
"""

import bisect
from collections import deque

import numpy as np


class JointBuffer:
    """Per-joint time series with bracketing interpolation."""

    def __init__(self, maxlen=2000):
        if int(maxlen) < 2:
            raise ValueError("joint state buffer length must be >= 2")
        self.maxlen = int(maxlen)
        self._t = {}
        self._q = {}
        self.count = 0

    def resize(self, maxlen):
        """Change the ring length, keeping the newest samples."""
        if int(maxlen) < 2:
            raise ValueError("joint state buffer length must be >= 2")
        self.maxlen = int(maxlen)
        for name in list(self._t):
            self._t[name] = deque(list(self._t[name])[-self.maxlen:], maxlen=self.maxlen)
            self._q[name] = deque(list(self._q[name])[-self.maxlen:], maxlen=self.maxlen)

    def add(self, names, positions, stamp):
        """Insert one message's samples; returns None or the reason it was refused."""
        if len(names) != len(positions):
            return f"name has {len(names)} entries but position has {len(positions)}"
        if len(set(names)) != len(names):
            return "duplicate joint names"
        q = np.asarray(positions, dtype=float)
        if not np.all(np.isfinite(q)) or not np.isfinite(stamp):
            return "non-finite joint positions or stamp"
        for n, v in zip(names, q):
            ts = self._t.setdefault(n, deque(maxlen=self.maxlen))
            qs = self._q.setdefault(n, deque(maxlen=self.maxlen))
            if ts and stamp < ts[-1]:
                # out of order (another publisher, or a replay): insert in place
                i = bisect.bisect_right(list(ts), stamp)
                tl, ql = list(ts), list(qs)
                tl.insert(i, stamp)
                ql.insert(i, v)
                ts.clear(), qs.clear()
                ts.extend(tl[-self.maxlen:]), qs.extend(ql[-self.maxlen:])
            else:
                ts.append(stamp)
                qs.append(v)
        self.count += 1
        return None

    def latest_stamp(self, names):
        """Return the oldest of the newest stamps of ``names`` (None if a joint was never seen)."""
        out = None
        for n in names:
            ts = self._t.get(n)
            if not ts:
                return None
            out = ts[-1] if out is None else min(out, ts[-1])
        return out

    def at(self, names, stamp, tolerance):
        """(positions, None) interpolated at ``stamp``, or (None, reason)."""
        out = []
        for n in names:
            ts = self._t.get(n)
            if not ts:
                return None, f"no joint state received for {n!r}"
            tl = list(ts)
            if stamp < tl[0]:
                return None, f"stamp {stamp:.6f} is older than the joint-state buffer (oldest {tl[0]:.6f})"
            i = bisect.bisect_left(tl, stamp)
            if i < len(tl) and tl[i] == stamp:
                out.append(self._q[n][i])
                continue
            if i >= len(tl):
                return None, f"no joint state for {n!r} after the stamp yet (newest {tl[-1]:.6f})"
            t0, t1 = tl[i - 1], tl[i]
            if stamp - t0 > tolerance or t1 - stamp > tolerance:
                return None, (f"no joint states for {n!r} within {tolerance:g} s of the stamp "
                              f"(bracket {t0:.6f} .. {t1:.6f})")
            q0, q1 = self._q[n][i - 1], self._q[n][i]
            out.append(q0 + (q1 - q0) * (stamp - t0) / (t1 - t0))
        return np.array(out), None

    def clear(self):
        """Forget every sample."""
        self._t.clear()
        self._q.clear()
