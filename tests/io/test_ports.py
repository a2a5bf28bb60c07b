"""The port probe the servers run before they bind."""

from __future__ import annotations

import socket

import pytest

from nvmp.io.ports import PortBusyError, check_port_free


def test_a_port_left_in_time_wait_by_a_stopped_server_is_free_and_a_listened_one_is_not():
    server = socket.socket()
    server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    server.bind(("127.0.0.1", 0))
    server.listen()
    port = server.getsockname()[1]
    client = socket.create_connection(("127.0.0.1", port))
    conn, _ = server.accept()
    with pytest.raises(PortBusyError, match="cannot listen"):
        check_port_free("127.0.0.1", port)
    conn.close()  # the server closes first: its side of the connection stays in TIME_WAIT
    client.recv(1)
    client.close()
    server.close()
    check_port_free("127.0.0.1", port)  # a restart right after a stop with tabs open must work
