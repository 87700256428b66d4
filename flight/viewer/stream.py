"""The recording stream: where it goes, opening it, asking live viewers to follow, closing it.

A flight goes to a Rerun recording through a :class:`rerun.RecordingStream`
that the caller opens (:func:`open_recording`) and passes in; nothing here
calls ``rr.init`` or touches Rerun's global recording, so two flights in one
process make two independent recordings.  What goes into the stream is
:mod:`.recorder`'s job.
"""

from __future__ import annotations

import logging
import threading
import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Literal, Protocol

import rerun as rr
import rerun.blueprint as rrb

from flight.viewer.schema import TIMELINE

if TYPE_CHECKING:
    from flight.viewer.process import ViewerProcess

__all__ = ["APPLICATION_ID", "RerunTargets", "ViewerControl", "close_recording", "follow_newest", "open_recording"]

log = logging.getLogger(__name__)

APPLICATION_ID = "flight-stack"
"""Rerun application id of every recording this package makes."""

_FLUSH_TIMEOUT_S = 10.0


@dataclass(frozen=True, slots=True)
class RerunTargets:
    """Where a recording goes; any combination, including none.

    Attributes
    ----------
    spawn_viewer:
        Start a local viewer (:class:`ViewerProcess`) and stream to it.
    connect_url:
        Stream to a viewer already running, ``rerun+http://HOST:PORT/proxy``.
    save_path:
        Write an ``.rrd`` file.
    """

    spawn_viewer: bool = False
    connect_url: str | None = None
    save_path: Path | None = None

    @property
    def enabled(self) -> bool:
        """Whether anything asked for a recording."""
        return self.spawn_viewer or self.connect_url is not None or self.save_path is not None


class ViewerControl(Protocol):
    """The part of :class:`rerun.Viewer` (a viewer's control API) used here."""

    def set_time(self, timeline: str, *, play_state: Literal["following"], recording: str) -> None:
        """Make ``timeline`` active in ``recording`` and set its play state."""


def open_recording(name: str, targets: RerunTargets, blueprint: rrb.Blueprint, *,
                   viewer: ViewerProcess | None = None, follow: bool = True,
                   connect_viewer: Callable[[str], ViewerControl] = rr.Viewer.connect) -> rr.RecordingStream:
    """A fresh recording (its own id) streaming to every target at once.

    ``viewer`` is the spawned viewer when ``targets.spawn_viewer`` is set.  With
    ``follow``, every live viewer (spawned or ``--rerun-connect``) is then told
    to follow the newest tick of ``vehicle_time`` (:func:`follow_newest`);
    ``connect_viewer`` opens the control connection (a stand-in in tests).
    """
    rec = rr.RecordingStream(APPLICATION_ID, recording_id=uuid.uuid4())
    live_urls: list[str] = []
    if viewer is not None:
        live_urls.append(viewer.url)
    if targets.connect_url is not None:
        live_urls.append(targets.connect_url)
    sinks: list[rr.GrpcSink | rr.FileSink] = [rr.GrpcSink(url) for url in live_urls]
    if targets.save_path is not None:
        targets.save_path.parent.mkdir(parents=True, exist_ok=True)
        sinks.append(rr.FileSink(str(targets.save_path)))
    rec.set_sinks(*sinks, default_blueprint=blueprint)
    rec.send_recording_name(name)
    if follow and live_urls:
        follow_newest(rec, live_urls, connect_viewer=connect_viewer)
    return rec


def follow_newest(rec: rr.RecordingStream, urls: Sequence[str], *,
                  connect_viewer: Callable[[str], ViewerControl] = rr.Viewer.connect,
                  open_wait_s: float = 2.0, answer_timeout_s: float = 5.0) -> bool:
    """Tell each live viewer at ``urls`` to follow the newest tick of this recording on ``vehicle_time``.

    Since Rerun 0.46 the play state is no longer part of a blueprint
    (``rrb.TimePanel`` has no ``play_state``, and a viewer ignores one in an
    older blueprint); a running viewer takes it through its control API,
    ``rerun.Viewer.set_time(..., play_state="following")``.  A 0.46 viewer also
    follows a live stream by default; this says so rather than relying on it.

    What has been logged is flushed first, so the viewer knows the recording
    (one that has not opened it yet is asked again for up to ``open_wait_s``).
    Each viewer gets ``answer_timeout_s`` in all: the call runs on a daemon
    thread, because a listener that accepts connections but never answers
    would block it indefinitely.  A viewer that refuses (another Rerun version)
    or does not answer is logged and never fails the flight.  Returns whether
    every viewer took it.
    """
    store_id = f"Recording:{APPLICATION_ID}:{rec.get_recording_id()}"
    try:
        rec.flush(timeout_sec=_FLUSH_TIMEOUT_S)
    except RuntimeError as exc:
        log.warning("Rerun: %s; the viewer may not follow the newest tick", exc)
        return False
    ok = True
    for url in urls:
        outcome: list[Exception | None] = []
        worker = threading.Thread(target=lambda u=url, out=outcome: out.append(_set_following(connect_viewer, u, store_id, open_wait_s)),
                                  name="rerun-follow", daemon=True)
        worker.start()
        worker.join(answer_timeout_s)
        if outcome and outcome[0] is None:
            continue
        ok = False
        error = outcome[0] if outcome else None
        if error is not None:
            reason = str(error).splitlines()[0] if str(error) else type(error).__name__
        else:
            reason = f"no answer within {answer_timeout_s:g} s"
        log.warning("Rerun: the viewer at %s did not take the play state 'following' (%s); it shows "
                    "the flight anyway. This is rerun-sdk %s: the viewer must match.", url, reason, rr.__version__)
    return ok


def _set_following(connect_viewer: Callable[[str], ViewerControl], url: str, store_id: str,
                   open_wait_s: float) -> Exception | None:
    """``set_time(following)`` on the viewer at ``url``; ``None`` once it took it, else the last error."""
    deadline = time.monotonic() + open_wait_s
    while True:
        try:
            connect_viewer(url).set_time(TIMELINE, play_state="following", recording=store_id)
            return None
        except (OSError, RuntimeError, ValueError) as exc:
            if "is not open" not in str(exc) or time.monotonic() >= deadline:
                return exc
            time.sleep(0.05)


def close_recording(rec: rr.RecordingStream) -> bool:
    """Flush what is buffered to every sink (bounded wait) and finish the file.

    Returns ``False`` (and logs a warning) when a viewer did not take
    everything in time; the run directory is written by then, so a viewer that
    went away never fails a flight.
    """
    try:
        rec.flush(timeout_sec=_FLUSH_TIMEOUT_S)
    except RuntimeError as exc:
        log.warning("Rerun: %s; the recording may be incomplete in the viewer", exc)
        rec.disconnect()
        return False
    rec.disconnect()
    return True
