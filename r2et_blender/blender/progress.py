"""Progress of a retarget, and the state machine behind the modal retarget operators.

:func:`.pipeline.retarget_steps` is the retarget as a generator of :class:`Progress` steps (read
the action a chunk of frames at a time, read the bodies, infer — in a worker thread for the
modal operators —, the readout, write the keys); ``operators.retarget_batch.batch_steps`` chains
one per action. A :class:`Job` advances such a generator one step at a time and cancels it;
:class:`ModalRun` drives a job from a modal operator's events and shows it with a
:class:`ModalUI` (the window manager's progress bar and a status bar line). Headless tests drive
a job, or a ``ModalRun`` with stand-in operators and events, directly.

Cancelling before the last step leaves the scene as it was: nothing is written before the last
step, and the reader restores the current frame (and the meshes it muted) when it is closed.
"""
from __future__ import annotations

import threading
import time
import traceback
from dataclasses import dataclass, replace

from ..core.errors import R2ETError

STAGES = ("start", "read", "bodies", "infer", "readout", "write")
_WEIGHTS = {"start": 0.0, "read": 0.45, "bodies": 0.1, "infer": 0.35, "readout": 0.05, "write": 0.05}
_LABELS = {"start": "Starting", "read": "Reading the action", "bodies": "Reading the bodies",
           "infer": "Retargeting", "readout": "Measuring the readout", "write": "Writing keys"}


class Cancelled(R2ETError):
    """The retarget was cancelled (Esc, or a progress callback that raises it); nothing changed."""


@dataclass(frozen=True)
class Progress:
    """One step of a retarget: ``done`` of ``total`` units (frames, or 1) of ``stage``; in a
    batch, of item ``item`` (0-based) of ``items``, named ``name``."""

    stage: str
    done: int = 1
    total: int = 1
    item: int = 0
    items: int = 1
    name: str = ""

    @property
    def fraction(self) -> float:
        """Rough share of the whole run done, 0–1 (fixed weights per stage)."""
        i = STAGES.index(self.stage)
        before = sum(_WEIGHTS[s] for s in STAGES[:i])
        part = self.done / self.total if self.total > 0 else 1.0
        one = min(1.0, before + _WEIGHTS[self.stage] * min(max(part, 0.0), 1.0))
        return min(1.0, (self.item + one) / max(1, self.items))

    def text(self) -> str:
        label = _LABELS.get(self.stage, self.stage)
        if self.total > 1:
            label = f"{label}: {self.done:,} of {self.total:,} frames"
        if self.items > 1 or self.name:
            label = f"action {self.item + 1} of {self.items} '{self.name}': {label}"
        return label

    def of_item(self, item: int, items: int, name: str) -> "Progress":
        return replace(self, item=item, items=items, name=name)


def drive(steps, progress=None):
    """Run a generator of :class:`Progress` to its end, calling ``progress`` with each step;
    returns the generator's value. If ``progress`` raises, the generator is closed first."""
    try:
        while True:
            try:
                step = next(steps)
            except StopIteration as done:
                return done.value
            if progress is not None:
                progress(step)
    finally:
        steps.close()


def stage(name: str, pairs):
    """Re-yield a generator of ``(done, total)`` pairs as :class:`Progress` of stage ``name``;
    returns its value and closes it when closed."""
    try:
        while True:
            try:
                done, total = next(pairs)
            except StopIteration as end:
                return end.value
            yield Progress(name, done, total)
    finally:
        pairs.close()


def in_worker(name: str, work, total: int, poll_s: float = 0.005):
    """Run ``work(report)`` in a daemon thread, yielding :class:`Progress` of stage ``name``
    while it runs; returns its value or raises its exception. ``report(done, total)`` is what
    the work calls as it goes (R²ET: per chunk of frames); once this generator is closed
    (cancel), ``report`` raises :class:`Cancelled` so the work stops at its next call, and its
    result is dropped. The work must not touch ``bpy``."""
    state = {"done": 0, "total": total}
    stop = threading.Event()
    box: dict = {}

    def report(done: int, of: int) -> None:
        if stop.is_set():
            raise Cancelled("Cancelled")
        state["done"], state["total"] = int(done), int(of)

    def run() -> None:
        try:
            box["value"] = work(report)
        except BaseException as exc:  # noqa: BLE001  (re-raised in the main thread)
            box["error"] = exc

    thread = threading.Thread(target=run, name=f"r2et-{name}", daemon=True)
    thread.start()
    try:
        while thread.is_alive():
            thread.join(poll_s)
            yield Progress(name, state["done"], state["total"])
    finally:
        stop.set()
    if "error" in box:
        raise box["error"]
    return box["value"]


def one_line(exc: BaseException) -> str:
    """An exception as the one line the UI shows (R2ETError messages as they are)."""
    text = str(exc).strip()
    first = text.splitlines()[0] if text else ""
    if isinstance(exc, R2ETError):
        return first or type(exc).__name__
    return f"Retarget failed: {type(exc).__name__}{': ' + first if first else ''}"


class Job:
    """A generator of :class:`Progress` (whose closing before its end leaves the scene as it
    was) advanced step by step: the modal operators' state machine.

    ``state``: RUNNING, then FINISHED (``report`` holds the generator's value), FAILED
    (``error`` holds the one-line message; the scene is as it was) or CANCELLED (the scene is as
    it was). ``progress`` is the last :class:`Progress`."""

    def __init__(self, steps):
        self._steps = steps
        self.state = "RUNNING"
        self.progress = Progress("start", 0, 1)
        self.report = None
        self.error = ""
        self.steps = 0

    @property
    def running(self) -> bool:
        return self.state == "RUNNING"

    def step(self) -> str:
        """Advance one step; returns the state."""
        if not self.running:
            return self.state
        try:
            self.progress = next(self._steps)
            self.steps += 1
        except StopIteration as done:
            self.report, self.state = done.value, "FINISHED"
            self.progress = Progress("write", 1, 1)
        except Exception as exc:  # noqa: BLE001  (the UI gets one line, the console the traceback)
            if not isinstance(exc, R2ETError):
                traceback.print_exc()
            self.error, self.state = one_line(exc), "FAILED"
            self._steps.close()
        return self.state

    def advance(self, budget_s: float = 0.05) -> str:
        """Steps for up to ``budget_s`` seconds (at least one); returns the state."""
        end = time.perf_counter() + budget_s
        self.step()
        while self.running and time.perf_counter() < end:
            self.step()
        return self.state

    def run(self):
        """All remaining steps; returns the report or raises R2ETError (message = ``error``)."""
        while self.step() == "RUNNING":
            pass
        if self.state == "FAILED":
            raise R2ETError(self.error)
        if self.state == "CANCELLED":
            raise Cancelled("Cancelled")
        return self.report

    def cancel(self) -> bool:
        """Stop before the keys are written (the scene stays as it was). False when it had
        already ended."""
        if not self.running:
            return False
        self._steps.close()
        self.state = "CANCELLED"
        return True


PASS_THROUGH = {"MOUSEMOVE", "INBETWEEN_MOUSEMOVE", "MIDDLEMOUSE", "WHEELUPMOUSE", "WHEELDOWNMOUSE",
                "TRACKPADPAN", "TRACKPADZOOM", "MOUSEROTATE", "NDOF_MOTION", "WINDOW_DEACTIVATE"}
"""Events a running retarget lets through (view navigation, other timers); every other one
is held back so that the scene cannot change under it. Esc cancels."""
STEP_BUDGET_S = 0.05
"""Time one timer event may spend on steps before the UI gets control back."""


class ModalRun:
    """A :class:`Job` shown by a :class:`ModalUI` and driven by a modal operator's events
    (testable with stand-in operators and events). ``finish(op, context, value)`` turns the
    job's value into the operator's return set and reports."""

    def __init__(self, context, job: Job, title: str, finish):
        self.job = job
        self.finish = finish
        self.ui = ModalUI(context, title)

    def handle(self, op, context, event) -> set:
        """Esc cancels, a timer event advances the job, navigation passes through, the rest is
        held back."""
        job, ui = self.job, self.ui
        if event.type == "ESC":
            if event.value != "PRESS":
                return {"RUNNING_MODAL"}
            job.cancel()
            ui.end()
            op.report({"WARNING"}, "Retarget cancelled; nothing was changed")
            return {"CANCELLED"}
        if event.type != "TIMER":
            through = event.type in PASS_THROUGH or event.type.startswith("TIMER")  # jobs, reports
            return {"PASS_THROUGH"} if through else {"RUNNING_MODAL"}
        job.advance(STEP_BUDGET_S)
        if job.state == "RUNNING":
            ui.update(job.progress)
            return {"RUNNING_MODAL"}
        ui.end()
        if job.state == "FINISHED":
            return self.finish(op, context, job.report)
        op.report({"ERROR"}, job.error)
        return {"CANCELLED"}

    def stop(self) -> None:
        """Blender cancels the operator (file loaded, window closed): stop, change nothing."""
        self.job.cancel()
        self.ui.end()


class ModalUI:
    """What a running modal retarget shows: the window manager's progress bar (0–100) and a
    status bar line ending in "Esc to cancel", driven by a window timer. Every call is a no-op
    where there is no window (headless)."""

    def __init__(self, context, title: str, interval_s: float = 0.02):
        self.title = title
        self.wm = getattr(context, "window_manager", None)
        self.window = getattr(context, "window", None)
        self.workspace = getattr(context, "workspace", None)
        self.timer = None
        self._last = (-1, "")
        if self.wm is not None and self.window is not None:
            self.timer = self.wm.event_timer_add(interval_s, window=self.window)
            self.wm.progress_begin(0, 100)
        self.update(Progress("start", 0, 1))

    def update(self, progress: Progress) -> None:
        pct = int(round(100 * progress.fraction))
        line = f"{self.title} — {progress.text()} ({pct} %) — Esc to cancel"
        if (pct, line) == self._last:
            return
        self._last = (pct, line)
        if self.wm is not None and self.window is not None:
            self.wm.progress_update(pct)
        if self.workspace is not None:
            self.workspace.status_text_set(line)

    @property
    def line(self) -> str:
        return self._last[1]

    def end(self) -> None:
        if self.timer is not None and self.wm is not None:
            self.wm.event_timer_remove(self.timer)
            self.timer = None
        if self.wm is not None and self.window is not None:
            self.wm.progress_end()
        if self.workspace is not None:
            self.workspace.status_text_set(None)
        self.wm = self.window = self.workspace = None
