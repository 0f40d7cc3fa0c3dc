"""Timing error histograms: how late releases leave and how long datagrams waited before ingress.

The emulator's added latency (measured delay minus the model's) has two parts it can see
itself: the time a datagram sat in its socket's kernel queue before the edge stamped it
(when the stamp is not the kernel's) and how late the release thread sent it after its
modelled release time. Both are counted per datagram in 10 us bins (1 ms past 10 ms) (one list index
per datagram, no allocation), so the final stats can say p50 / p99 / max without keeping
every value.
"""

from __future__ import annotations

FINE_S, FINE_BINS = 1e-5, 1000  # 10 us bins up to 10 ms
COARSE_S, N_BINS = 1e-3, 1000 + 9990  # then 1 ms bins up to 10 s; later values in the last bin (max_s is exact)


def _upper_edge_s(i: int) -> float:
    return (i + 1) * FINE_S if i < FINE_BINS else 0.01 + (i - FINE_BINS + 1) * COARSE_S


class TimingHistogram:
    """Counts of non-negative durations in 10 us bins; ``add`` is called on one thread."""

    def __init__(self) -> None:
        self._bins = [0] * N_BINS
        self.n = 0
        self.max_s = 0.0

    def add(self, d_s: float) -> None:
        """One duration (negative counts as 0: an early release or a clock step); the bin computed
        inline (two or three calls per datagram)."""
        if d_s < 0.01:
            i = int(d_s * 1e5) if d_s > 0.0 else 0
        else:
            i = min(FINE_BINS + int(d_s * 1e3) - 10, N_BINS - 1)
        self._bins[i] += 1
        self.n += 1
        if d_s > self.max_s:
            self.max_s = d_s

    def merged(self, *others: "TimingHistogram") -> "TimingHistogram":
        """A new histogram holding this one's counts and ``others``'."""
        out = TimingHistogram()
        for h in (self, *others):
            out._bins = [a + b for a, b in zip(out._bins, h._bins)]
            out.n += h.n
            out.max_s = max(out.max_s, h.max_s)
        return out

    def quantile_s(self, q: float) -> float:
        """Upper edge of the bin holding quantile ``q`` (0 when empty)."""
        if self.n == 0:
            return 0.0
        rank, seen = q * self.n, 0
        for i, c in enumerate(self._bins):
            seen += c
            if seen >= rank and c:
                return min(_upper_edge_s(i), self.max_s) if i < N_BINS - 1 else self.max_s
        return self.max_s

    def summary_ms(self) -> dict:
        """``{"n", "p50_ms", "p99_ms", "p999_ms", "max_ms"}`` (bin upper edges: 0.01 ms resolution below 10 ms, 1 ms above)."""
        return {"n": self.n, **{f"{k}_ms": round(1e3 * self.quantile_s(q), 3)
                                for k, q in (("p50", 0.5), ("p99", 0.99), ("p999", 0.999))},
                "max_ms": round(1e3 * self.max_s, 3)}
