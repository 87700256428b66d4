"""Unit tests of :mod:`flight.viewer.options`: the command line's Rerun options."""

from __future__ import annotations

import argparse
import socket

import pytest

from flight.errors import ConfigError
from flight.viewer.options import targets_from_args


def test_that_a_connect_address_must_be_a_rerun_grpc_url_with_something_listening() -> None:
    # Fixture: a loopback listener stands in for a viewer
    with socket.create_server(("127.0.0.1", 0)) as listener:
        port = listener.getsockname()[1]
        args = argparse.Namespace(viewer=False, rerun_connect=f"127.0.0.1:{port}", rerun_save=None)
        # Test / Assert
        with pytest.raises(ConfigError, match="rerun\\+http"):
            targets_from_args(args)
        args.rerun_connect = f"rerun+http://127.0.0.1:{port}/proxy"
        assert targets_from_args(args).enabled
    with pytest.raises(ConfigError, match="nothing accepts connections"):
        targets_from_args(args)
