"""The job row of the dock widget: progress bar, Cancel, status line; background jobs.

:class:`JobPanel` runs one background job at a time (:meth:`JobPanel.start`): ``job(progress)``
in a worker thread, then ``done(value)`` in the GUI thread. ``progress(stage, fraction)``
moves the progress bar (``fraction`` in [0, 1]); after Cancel it raises :class:`_Cancelled`,
so the job stops at its next stage boundary (a job cannot be interrupted inside a stage,
whose value is then dropped when it arrives), and whatever the job would have replaced
stays. Warnings of a job (every ``UserWarning``, and log records at WARNING or above of the
``napari_volume_puzzle`` loggers from the job's thread) become notifications.

Every message of the widget goes through :meth:`JobPanel.notify`: the status line and a
napari notification, never a traceback dialog.
"""

from __future__ import annotations

import logging
import threading
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from napari.utils.notifications import show_error, show_info, show_warning
from qtpy.QtCore import Signal
from qtpy.QtWidgets import QHBoxLayout, QLabel, QProgressBar, QPushButton, QVBoxLayout, QWidget

__all__ = ["JobPanel"]

logger = logging.getLogger(__name__)
#: the logger hierarchy whose warnings during a job become notifications
_PACKAGE_LOGGER = __name__.split(".")[0]

#: what a cancelled job leaves, unless its caller says otherwise
KEPT = "the previous result and colours are kept"


class _Cancelled(Exception):
    """Raised by a job's progress callback after Cancel: the job stops at that stage boundary."""


class _ThreadRecords(logging.Handler):
    """Collects the messages of the WARNING+ records one thread logs."""

    def __init__(self, thread_id: int) -> None:
        super().__init__(logging.WARNING)
        self.thread_id = thread_id
        self.messages: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        if record.thread != self.thread_id:
            return
        try:
            self.messages.append(record.getMessage())
        except Exception:  # a bad format string: logging's own report, never the job's failure
            self.handleError(record)


@dataclass
class _Job:
    """One background job: its name, cancel flag and what it warned."""

    what: str
    kept: str
    cancel: threading.Event = field(default_factory=threading.Event)
    warnings: list = field(default_factory=list)
    logged: list[str] = field(default_factory=list)


class JobPanel(QWidget):
    """Progress bar, Cancel button and status line; runs the background jobs.

    Attributes
    ----------
    progress, cancel_button, status
        The controls (Qt widgets).
    last_message : (level, text) or None
        The latest :meth:`notify`.
    closed : bool
        Set when the owner closed: a job that ends then applies nothing (an error is
        still a napari notification).

    Signals
    -------
    progress_changed(str, float)
        A job's ``progress(stage, fraction)`` (emitted from the worker thread).
    busy_changed(bool)
        A job started (True) or ended (False; not once :attr:`closed`).
    message(str, str)
        ``(level, text)`` of every :meth:`notify`.
    cancelling()
        Cancel took effect: the job stops at its next stage boundary.
    cancelled()
        A cancelled job ended (its value, if any, dropped).
    """

    progress_changed = Signal(str, float)
    busy_changed = Signal(bool)
    message = Signal(str, str)
    cancelling = Signal()
    cancelled = Signal()

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.last_message: tuple[str, str] | None = None
        self.closed = False
        self._worker: Any = None
        self._job: _Job | None = None
        self.progress_changed.connect(self.show_progress)
        row = QHBoxLayout()
        self.progress = QProgressBar()
        self.progress.setRange(0, 100)
        self.progress.setValue(0)
        self.progress.setFormat("%p%")
        row.addWidget(self.progress, 1)
        self.cancel_button = QPushButton("Cancel")
        self.cancel_button.setToolTip("stop the running job at its next stage; the previous state is kept")
        self.cancel_button.setEnabled(False)
        self.cancel_button.clicked.connect(self.cancel)
        row.addWidget(self.cancel_button)
        lay = QVBoxLayout(self)
        lay.setContentsMargins(9, 4, 9, 6)
        lay.addLayout(row)
        self.status = QLabel("")
        self.status.setWordWrap(True)
        lay.addWidget(self.status)

    # ------------------------------------------------------------------ messages
    def notify(self, level: str, text: str) -> None:
        """Show ``text`` in the status line and as a napari notification (``level``:
        ``"info"``, ``"warning"`` or ``"error"``)."""
        self.last_message = (level, text)
        colour = {"error": "#ff6b6b", "warning": "#f0c674"}.get(level, "")
        self.status.setStyleSheet(f"color: {colour};" if colour else "")
        self.status.setText(text)
        self.message.emit(level, text)
        (show_error if level == "error" else show_warning if level == "warning" else show_info)(text)

    def show_status(self, text: str) -> None:
        """``text`` in the status line only."""
        self.status.setStyleSheet("")
        self.status.setText(text)

    def guard(self, what: str, fn: Callable, *args: Any) -> Any:
        """Call ``fn``; a ValueError/OSError/TypeError/KeyError becomes an error notification
        (and None is returned)."""
        try:
            return fn(*args)
        except (ValueError, TypeError, OSError, KeyError) as exc:
            logger.debug("%s failed", what, exc_info=True)
            self.notify("error", f"{what}: {exc}")
            return None

    def show_warnings(self, caught: Sequence, logged: Sequence[str] = ()) -> None:
        """UserWarnings and logged warning messages become warning notifications (each
        text once); other warnings are re-issued."""
        shown: set[str] = set()

        def once(text: str) -> None:
            if text not in shown:
                shown.add(text)
                self.notify("warning", text)

        for w in caught:
            if issubclass(w.category, UserWarning):
                once(str(w.message))
            else:
                warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
        for text in logged:
            once(text)

    def show_progress(self, stage: str, fraction: float) -> None:
        """The progress bar at ``fraction`` (in [0, 1]) of ``stage``."""
        self.progress.setValue(int(round(100 * float(fraction))))
        self.progress.setFormat(f"{stage} %p%")

    # ------------------------------------------------------------------ jobs
    @property
    def busy(self) -> bool:
        """True while a background job runs."""
        return self._worker is not None

    @property
    def worker(self) -> Any:
        """The running job's napari worker (None when none runs)."""
        return self._worker

    def refuse_if_busy(self) -> bool:
        """True (and a status line saying so) while a job runs."""
        if self._worker is not None:
            self.show_status("busy: a computation is running; wait for it to finish")
            return True
        return False

    def start(
        self,
        job: Callable[[Callable[[str, float], None]], Any],
        done: Callable[[Any], None],
        what: str,
        kept: str = KEPT,
    ) -> None:
        """Run ``job(progress)`` in a worker thread, then ``done(value)`` in the GUI thread.

        ``progress(stage, fraction)`` moves the progress bar; after :meth:`cancel` it raises
        :class:`_Cancelled`, so the job stops at its next stage boundary, and a value that
        still arrives is dropped. ``kept`` says what a cancel leaves as it was. An
        exception of ``done`` is an error notification.
        """
        from napari.qt.threading import thread_worker

        state = _Job(what, kept)

        def progress(stage: str, fraction: float) -> None:
            if state.cancel.is_set():
                raise _Cancelled(what)
            self.progress_changed.emit(str(stage), float(fraction))

        def recorded() -> Any:
            # warnings of the numerics, and what they log at WARNING or above from this
            # thread, come back to the GUI thread
            handler = _ThreadRecords(threading.get_ident())
            package = logging.getLogger(_PACKAGE_LOGGER)
            package.addHandler(handler)
            try:
                with warnings.catch_warnings(record=True) as caught:
                    warnings.simplefilter("always")
                    try:
                        return job(progress)
                    finally:
                        state.warnings = list(caught)
            finally:
                package.removeHandler(handler)
                state.logged = list(handler.messages)

        def returned(value: Any) -> None:
            # the job is over once its value is handled (the ``finally``): a Run clicked
            # right after it, before the thread's ``finished`` arrives, is not refused as busy
            try:
                if self.closed:  # the user closed the widget meanwhile: leave their layer alone
                    logger.info("%s finished after the widget was closed; its result is dropped", what)
                    return
                if state.cancel.is_set():  # finished before a stage boundary noticed the cancel
                    self._on_cancelled(state)
                    return
                self.show_warnings(state.warnings, state.logged)
                try:
                    done(value)
                except Exception as exc:  # showing the value failed: a notification, never a traceback
                    logger.debug("%s: showing the result failed", what, exc_info=True)
                    self.notify("error", f"{what}: {exc}")
            finally:
                self._on_finished(worker)

        def errored(exc: BaseException) -> None:
            try:
                if state.cancel.is_set() or isinstance(exc, _Cancelled):
                    logger.debug("%s stopped after cancel", what, exc_info=exc)
                    if not self.closed:
                        self._on_cancelled(state)
                    return
                if not self.closed:
                    self.show_warnings(state.warnings, state.logged)
                self._on_error(what, exc)
            finally:
                self._on_finished(worker)

        worker = thread_worker(recorded, ignore_errors=True, start_thread=False)()
        worker.returned.connect(returned)
        worker.errored.connect(errored)
        worker.finished.connect(lambda: self._on_finished(worker))
        self._worker = worker
        self._job = state
        self._set_busy(True)
        self.progress.setValue(0)
        self.progress.setFormat("%p%")
        self.show_status(f"{what}...")
        worker.start()

    def cancel(self) -> None:
        """Stop the running job at its next stage boundary; what it would replace stays as
        it is (nothing to do when no job runs)."""
        job = self._job
        if self._worker is None or job is None or job.cancel.is_set():
            return
        job.cancel.set()
        self.cancelling.emit()
        self.cancel_button.setEnabled(False)
        self.cancel_button.setText("Cancelling...")
        self.show_status(f"cancelling {job.what}: it stops at the end of the current stage")

    def _on_cancelled(self, job: _Job) -> None:
        self.cancelled.emit()
        self.progress.setValue(0)
        self.progress.setFormat("cancelled")
        self.notify("info", f"{job.what} cancelled: {job.kept}")

    def _on_error(self, what: str, exc: BaseException) -> None:
        logger.debug("%s failed", what, exc_info=exc)
        if self.closed:  # no status line any more (its Qt side may be gone): napari's only
            show_error(f"{what}: {exc}")
            return
        self.notify("error", f"{what}: {exc}")

    def _on_finished(self, worker: Any) -> None:
        if self._worker is worker:
            self._worker = None
            self._job = None
            if self.closed:
                return
            self._set_busy(False)

    def _set_busy(self, busy: bool) -> None:
        self.cancel_button.setEnabled(busy)
        self.cancel_button.setText("Cancel")
        self.busy_changed.emit(busy)
