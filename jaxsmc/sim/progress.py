"""Progress from inside a running rollout: its step count, sent to the host while it runs.

A chunk of the RLV's whole reentry (3.1e6 steps) runs for over 20 minutes, and a progress
bar that moves only when a chunk ends says nothing for that long. The rollout's outermost scan
(over checkpointed blocks of about √m control periods, or over logged blocks, ``sim.rollout``)
calls ``tick`` with the steps done so far, about ``TICKS_PER_RUN`` times per run of at least
``TICK_MIN_STEPS`` steps; ``tick`` hands them to the sink that ``reporting`` installs, or drops
them. The call is compiled into such a rollout whether a sink is installed or not, so installing
one never changes the program, its cache key or its bits (``tests/test_progress.py``).
"""

from __future__ import annotations

import contextlib
import sys
import threading

import jax
import numpy as np

__all__ = [
    "tick",
    "ticking",
    "reporting",
    "steps_done",
    "into_bar",
    "bar",
    "TICK_MIN_STEPS",
    "TICKS_PER_RUN",
]

_LOCK = threading.Lock()
_SINK = None


def _host_tick(k) -> None:
    sink = _SINK
    if sink is not None:
        try:
            sink(int(np.asarray(k)))
        except Exception:  # noqa: BLE001 - a display that fails must not fail the run
            pass


#: Runs shorter than this many steps send no ticks: they end within seconds, and a host call
#: (tens of µs) per iteration would cost a light loop several per cent.
TICK_MIN_STEPS = 20_000

#: A long run ticks at most this many times (at least half as many when its scan is that long).
TICKS_PER_RUN = 100


def ticking(body, n_steps: int, n_iter: int):
    """``body`` of a ``lax.scan`` of ``n_iter`` iterations over a run of ``n_steps`` steps, whose
    carry starts with the int step counter, made to ``tick`` it after every
    ⌈``n_iter / TICKS_PER_RUN``⌉-th iteration; ``body`` itself for a run under ``TICK_MIN_STEPS``.
    The decision is static (it depends on the run's length only), so a program either always
    ticks or never does."""
    if n_steps < TICK_MIN_STEPS or n_iter < 2:
        return body
    per_iter = n_steps // n_iter
    every = -(-n_iter // TICKS_PER_RUN)

    def wrapped(c, x):
        c, y = body(c, x)
        k = c[0]
        jax.lax.cond((k // per_iter) % every == 0, tick, lambda _: None, k)
        return c, y

    return wrapped


def tick(k) -> None:
    """Report ``k`` (the unbatched int step counter) to the installed sink, if any; jittable.

    ``k`` must stay unbatched under ``vmap`` (the rollout's is), so the host is called once per
    iteration rather than once per sample."""
    jax.debug.callback(_host_tick, k)


@contextlib.contextmanager
def reporting(sink):
    """Within the block, ``sink(k)`` receives the step counts that running rollouts ``tick``.

    The sink runs on one of XLA's host threads, once per tick (for a block sharded over several
    devices, once: the callback runs on one device), and more than once under a transformation
    that repeats the forward pass: keep it cheap and let it tolerate counts out of order
    (``steps_done`` does); an exception it raises is dropped. One sink at a time per process:
    while one is installed, another ``reporting`` (a second study in another thread) installs
    nothing, and its run goes on unwatched."""
    global _SINK
    with _LOCK:
        mine = _SINK is None
        if mine:
            _SINK = sink
    try:
        yield
    finally:
        if mine:
            with _LOCK:
                _SINK = None


class steps_done:
    """A sink that turns the ticks of ``blocks`` consecutive block sweeps of ``n_steps`` steps
    each into the fraction done, and calls ``update(fraction)`` when it moves by ``every``.

    A block sweep's counts rise from 0 to ``n_steps``; a count that falls by more than half of
    ``n_steps`` starts the next sweep."""

    def __init__(self, n_steps: int, blocks: int, update, every: float = 0.01):
        self.n_steps, self.blocks, self.update, self.every = (
            int(n_steps),
            int(blocks),
            update,
            every,
        )
        self.sweep, self.last, self.shown = 0, 0, 0.0

    def __call__(self, k: int) -> None:
        if k < self.last - self.n_steps // 2:
            self.sweep += 1
        self.last = k
        frac = min(1.0, (self.sweep + min(k, self.n_steps) / self.n_steps) / self.blocks)
        if frac - self.shown >= self.every * (1 - 1e-9) or (frac == 1.0 > self.shown):
            self.shown = frac
            self.update(frac)


def into_bar(bar, n_samples: int, n_steps: int, blocks: int):
    """``reporting`` into a tqdm ``bar``: while the block runs, the bar moves from its count now
    by up to ``n_samples``, as ``blocks`` sweeps of ``n_steps`` steps get done (with tqdm's own
    rate limit and ETA). A postfix ("compiling …") is cleared at the first move: it compiled."""
    start = bar.n

    def update(frac):
        if bar.postfix:
            bar.set_postfix_str("", refresh=False)
        new = start + int(frac * n_samples)
        if new > bar.n:
            bar.update(new - bar.n)

    return reporting(steps_done(n_steps, blocks, update))


@contextlib.contextmanager
def bar(desc: str, total: int, n_steps: int, blocks: int, unit: str, note: str = "", **tqdm_kw):
    """A tqdm bar on stderr over ``total`` units, moved by the ticks of the block's ``blocks``
    sweeps of ``n_steps`` steps (``into_bar``) and full when the block ends; ``note``: a postfix
    shown until the first tick (e.g. "compiling")."""
    from tqdm.auto import tqdm

    with tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, **tqdm_kw) as b:
        if note:
            b.set_postfix_str(note, refresh=True)
        with into_bar(b, total, n_steps, blocks):
            yield b
        b.update(total - b.n)
