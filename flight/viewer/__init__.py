"""Live and recorded traces in the Rerun viewer.

Imported only when a viewer is asked for (``--viewer``, ``--rerun-connect``,
``--rerun-save``): it loads rerun.  The CLI uses the three functions below.

The modules, each using only those above it:

- :mod:`.schema`: the timeline and the entity tree, the contract of every recording;
- :mod:`.process`: the native viewer, started as a child process or checked reachable;
- :mod:`.layout`: the blueprints, which views show which entities;
- :mod:`.stream`: a recording stream to its targets (viewers, a file), the follow request, closing;
- :mod:`.recorder`: the scene, samples rows and events written into a stream;
- :mod:`.sink`: the live sink, streaming a flight while it flies;
- :mod:`.replay`: a run directory's recording rebuilt from its files;
- :mod:`.options`: the command line's Rerun options, tying the others together.
"""

from flight.viewer.options import replay_from_args, show_plan_from_args, sinks_from_args

__all__ = ["replay_from_args", "show_plan_from_args", "sinks_from_args"]
