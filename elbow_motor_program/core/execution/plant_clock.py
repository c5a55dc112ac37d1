"""The plant clock as a client sees it: from the stamps of the plant's measurements and the
local clock at their arrival, where the plant clock is now.

A program for execution carries the plant-clock instant of its t = 0, and the plant refuses one
that is stale on arrival (``max_start_delay``): a client must never place the plant clock
behind where it is. Arrivals come late by a varying delivery delay (a loaded machine, a busy
executor) and a plant may run on simulated time at its own rate, so the estimate follows the
upper envelope of the offsets (stamp - local clock): the freshest arrivals, which delay least.
Over a window of ``window`` seconds the envelope's slope in its older and newer half gives the
rate; a plant within ``real_time_tolerance`` of rate 1 runs in real time and is at the local
clock plus its freshest offset, one on simulated time at its freshest stamp carried on at its
rate. Until ``min_span`` of arrivals the plant is taken to run in real time (a plant on
simulated time is slower, mostly: an estimate ahead of the plant only delays a program's start,
one behind would make it stale).
"""

import collections

#: Seconds of arrivals the estimate looks at, the shortest span that measures a rate, how close
#: to 1 a rate is real time, and the spacing of the arrivals kept (the freshest of each bucket).
WINDOW = 2.0
MIN_SPAN = 1.0
REAL_TIME_TOLERANCE = 0.05
BUCKET = 0.01


class PlantClock:
    """Estimate of a plant's clock from (local ns, plant stamp ns) pairs at arrival."""

    def __init__(self, window=WINDOW, min_span=MIN_SPAN, real_time_tolerance=REAL_TIME_TOLERANCE):
        self.window, self.min_span, self.tolerance = window, min_span, real_time_tolerance
        self._arrivals = collections.deque()  # (local ns, offset ns), local increasing
        self._bucket_start = None
        self._fitted = None  # the fit of the arrivals as they are (None: to be made)

    def observe(self, local_ns, stamp_ns):
        """A measurement stamped ``stamp_ns`` (plant clock) arrived at ``local_ns``."""
        arrival = (int(local_ns), int(stamp_ns) - int(local_ns))
        if self._bucket_start is not None and arrival[0] - self._bucket_start < BUCKET * 1e9:
            if arrival[1] <= self._arrivals[-1][1]:
                return
            self._arrivals.pop()
        else:
            self._bucket_start = arrival[0]
        self._arrivals.append(arrival)
        self._fitted = None
        horizon = arrival[0] - int(self.window * 1e9)
        while len(self._arrivals) > 2 and self._arrivals[0][0] < horizon:
            self._arrivals.popleft()

    @property
    def known(self):
        return bool(self._arrivals)

    def _freshest(self, arrivals, slope):
        """The arrival that came with the least delay, the offsets detrended by ``slope``
        (rate - 1): the largest offset above the line."""
        t0 = self._arrivals[-1][0]
        return max(arrivals, key=lambda a: a[1] - slope * (a[0] - t0))

    def _fit(self):
        """(rate, freshest arrival): the slope of the envelope between the freshest arrival of
        the older and of the newer half, refined once on the detrended offsets."""
        if self._fitted is None:
            self._fitted = self._fit_arrivals()
        return self._fitted

    def _fit_arrivals(self):
        arrivals = self._arrivals
        if arrivals[-1][0] - arrivals[0][0] < self.min_span * 1e9:
            return 1.0, self._freshest(arrivals, 0.0)
        middle = (arrivals[0][0] + arrivals[-1][0]) // 2
        older = [a for a in arrivals if a[0] <= middle]
        newer = [a for a in arrivals if a[0] > middle]
        slope = 0.0
        for _ in range(2):
            (t1, o1), (t2, o2) = self._freshest(older, slope), self._freshest(newer, slope)
            slope = (o2 - o1) / (t2 - t1) if t2 > t1 else 0.0
        return 1.0 + slope, self._freshest(arrivals, slope)

    @property
    def rate(self):
        """Plant seconds per local second (1 until ``min_span`` of arrivals)."""
        return self._fit()[0] if self._arrivals else 1.0

    @property
    def real_time(self):
        return abs(self.rate - 1.0) < self.tolerance

    def now(self, local_ns):
        """The plant clock at local time ``local_ns`` (None before any arrival)."""
        if not self._arrivals:
            return None
        rate, (t, offset) = self._fit()
        if abs(rate - 1.0) < self.tolerance:
            return int(local_ns) + max(o for _, o in self._arrivals)
        return t + offset + int(rate * (int(local_ns) - t))
