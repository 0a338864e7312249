"""What a loop that must keep a 1 ms period measures of itself: a log written in place, the
garbage collector's pauses, the process memory and the `realtime` figures of metrics.json."""

import gc
import os
import time

import numpy as np

PAGE = os.sysconf("SC_PAGE_SIZE")


def rss_mb() -> float:
    """The process's resident memory [MB]."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * PAGE / 1e6


class Log:
    """Rows of fixed-width columns in arrays allocated once: a tick writes into them and
    allocates nothing. Pages are touched as rows fill, so the process memory grows by what the
    log holds and by nothing else (`nbytes`)."""

    def __init__(self, rows: int, columns: dict[str, int]):
        self.arrays = {name: np.zeros((rows, width)) for name, width in columns.items()}
        self.count = 0
        self.rows = rows

    @property
    def nbytes(self) -> int:
        return sum(a.nbytes for a in self.arrays.values())

    def full(self) -> bool:
        return self.count >= self.rows

    def put(self, name: str, value) -> None:
        """Column `name` of the row being written."""
        self.arrays[name][self.count] = value

    def next(self) -> None:
        self.count += 1

    def result(self) -> dict[str, np.ndarray]:
        """The rows written, one array per column (vectors of width 1 flattened)."""
        out = {}
        for name, a in self.arrays.items():
            rows = a[: self.count]
            out[name] = rows[:, 0] if a.shape[1] == 1 else rows
        return out


class GcWatch:
    """Counts the garbage collector's runs and their longest pause while `active`.

    `start()` collects once and freezes what set-up made (gc.freeze: those objects are never
    scanned again), so that a collection during the loop scans only what the loop made."""

    def __init__(self):
        self.count = [0, 0, 0]
        self.pause_max = 0.0
        self._t0 = 0.0

    def _callback(self, phase: str, info: dict) -> None:
        if phase == "start":
            self._t0 = time.perf_counter()
        else:
            self.count[info["generation"]] += 1
            self.pause_max = max(self.pause_max, time.perf_counter() - self._t0)

    def start(self) -> None:
        gc.collect()
        gc.freeze()
        gc.callbacks.append(self._callback)

    def stop(self) -> None:
        if self._callback in gc.callbacks:
            gc.callbacks.remove(self._callback)
        gc.unfreeze()


def realtime_figures(
    tick_s: np.ndarray,
    age_s: np.ndarray,
    to_command_s: np.ndarray,
    period: float,
    rss: tuple[float, float],
    log_mb: float,
    gc_watch: GcWatch,
) -> dict:
    """The `realtime` section of a drive's metrics.json, from its per-tick timings [s]."""

    def us(a, f):
        return float(f(a) * 1e6) if a.size else 0.0

    return {
        "ticks": int(tick_s.size),
        "period_ms": period * 1e3,
        "overruns": int(np.count_nonzero(tick_s > period)),
        "tick_us_median": us(tick_s, np.median),
        "tick_us_p99": us(tick_s, lambda a: np.percentile(a, 99)),
        "tick_us_max": us(tick_s, np.max),
        "status_age_ms_max": float(age_s.max() * 1e3) if age_s.size else 0.0,
        "status_to_command_us_median": us(to_command_s, np.median),
        "status_to_command_us_p99": us(to_command_s, lambda a: np.percentile(a, 99)),
        "rss_mb_start": rss[0],
        "rss_mb_end": rss[1],
        "log_mb": log_mb,
        "gc_collections": list(gc_watch.count),
        "gc_pause_us_max": gc_watch.pause_max * 1e6,
    }
