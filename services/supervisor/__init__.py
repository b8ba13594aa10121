"""The supervisor: lease table for control of actors, and the safety oracle (docs/architecture.md)."""
from services.supervisor.core import NO_STATION, ORACLE, Lease, Supervisor, SupervisorConfig

__all__ = ["NO_STATION", "ORACLE", "Lease", "Supervisor", "SupervisorConfig"]
