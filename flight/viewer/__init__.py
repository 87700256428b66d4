"""Live and recorded traces in the Rerun viewer.

Imported only when a viewer is asked for (``--viewer``, ``--rerun-connect``,
``--rerun-save``): it loads rerun.  The CLI uses the three functions below.
"""

from flight.viewer.recording import replay_from_args, show_plan_from_args, sinks_from_args

__all__ = ["replay_from_args", "show_plan_from_args", "sinks_from_args"]
