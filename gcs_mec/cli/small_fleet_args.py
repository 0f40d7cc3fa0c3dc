"""``--small-fleet auto|off`` and ``--small-fleet-below N``: shared by ``serve`` and ``sweep``."""

from __future__ import annotations

from missions.cli import number

from gcs_mec.twin.small_fleet import DEFAULT_BELOW, SMALL_FLEET_CHOICES, config_for


def add_small_fleet_arguments(parser, default: str) -> None:
    parser.add_argument("--small-fleet", choices=SMALL_FLEET_CHOICES, default=default,
                        help="beyond the paper: with fewer vehicles than --small-fleet-below, the MEC guides them to "
                             f"the multilateration estimate (a triangle spiral until it is well-posed) (default {default})")
    parser.add_argument("--small-fleet-below", type=number(int, min_value=1, name="--small-fleet-below"),
                        default=DEFAULT_BELOW, metavar="N",
                        help=f"fleet size from which PSO takes over again (default {DEFAULT_BELOW})")


def small_fleet_from(args, mission):
    """The :class:`~gcs_mec.twin.small_fleet.SmallFleetConfig` the flags ask for, or None (off)."""
    return config_for(args.small_fleet, args.small_fleet_below, mission)
