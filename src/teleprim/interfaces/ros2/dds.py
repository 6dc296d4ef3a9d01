"""Where DDS talks: the Cyclone DDS configuration of teleprim's ROS 2 processes.

Cyclone DDS reads its configuration from ``CYCLONEDDS_URI`` (a file or inline XML) when a
process creates its first participant. On a robot's network the default (discovery by
multicast on the default interface, as ROS 2 itself does) or the user's own file is right,
and teleprim leaves it alone. On one machine, :func:`loopback_config` keeps every packet on
127.0.0.1: the loopback interface has no multicast, so participants find each other by
unicast to the peer 127.0.0.1, probing the ports of participant indices 0 to
``max_participants - 1`` of the domain (each domain id has its own ports, so parallel runs on
different ids do not meet).
"""

from __future__ import annotations

import os

from teleprim.errors import ArgumentError

#: The environment variable Cyclone DDS reads its configuration from.
URI_VARIABLE = "CYCLONEDDS_URI"
#: ROS 2's domain ids (ROS_DOMAIN_ID) that map to valid DDS ports.
DOMAIN_IDS = range(0, 233)


def loopback_config(max_participants: int = 16) -> str:
    """Cyclone DDS XML that keeps discovery and data on 127.0.0.1 (unicast only)."""
    return ("<CycloneDDS><Domain id=\"any\"><General><Interfaces><NetworkInterface address=\"127.0.0.1\"/>"
            "</Interfaces><AllowMulticast>false</AllowMulticast></General><Discovery>"
            "<ParticipantIndex>auto</ParticipantIndex>"
            f"<MaxAutoParticipantIndex>{int(max_participants) - 1}</MaxAutoParticipantIndex>"
            "<Peers><Peer address=\"127.0.0.1\"/></Peers></Discovery></Domain></CycloneDDS>")


def use_loopback(environ: dict[str, str] | None = None) -> None:
    """Set ``CYCLONEDDS_URI`` to :func:`loopback_config` in ``environ`` (default: this process's
    environment; call before the first participant is created)."""
    (os.environ if environ is None else environ)[URI_VARIABLE] = loopback_config()


def check_domain_id(domain_id: int) -> int:
    """``domain_id`` if it is a valid ROS 2 domain id (0 to 232).

    Raises
    ------
    ArgumentError
        Otherwise.
    """
    if not isinstance(domain_id, int) or isinstance(domain_id, bool) or domain_id not in DOMAIN_IDS:
        raise ArgumentError(f"domain_id must be an integer in [0, 232], got {domain_id!r}", parameter="domain_id")
    return domain_id


__all__ = ["DOMAIN_IDS", "URI_VARIABLE", "check_domain_id", "loopback_config", "use_loopback"]
