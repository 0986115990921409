"""Private ROS domains for test and benchmark runs (no rclpy).

A domain id is held with an exclusive lock file (/tmp/cdpr-ros-domain-<id>.lock) for the life of
the process, so concurrent runs on one machine never share a domain; ROS_DOMAIN_ID and
localhost-only discovery are set in os.environ and inherited by child processes. A process that
starts nodes in its domain passes the lock to them (``Popen(pass_fds=domain_lock_fds())``): an
flock belongs to the open file description, which every holder of the descriptor shares, so the
domain stays reserved until the last of them exits, even when the reserving process is killed
with SIGKILL while its nodes still shut down.
"""

from __future__ import annotations

import fcntl
import os

_LOCK = None


def reserve_ros_domain(first: int, last: int, random_start: bool = False) -> int:
    """Reserve a free ROS_DOMAIN_ID in [first, last] and export it (idempotent per process).

    random_start: try ids from a random offset so concurrent manual runs rarely collide first."""
    global _LOCK
    if _LOCK is not None:
        return int(os.environ["ROS_DOMAIN_ID"])
    span = last - first + 1
    start = int.from_bytes(os.urandom(2), "little") % span if random_start else 0
    for i in range(span):
        domain = first + (start + i) % span
        handle = open(f"/tmp/cdpr-ros-domain-{domain}.lock", "w")  # noqa: SIM115 (held open: the lock lives as long as the handle)
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.close()
            continue
        _LOCK = handle
        os.environ["ROS_DOMAIN_ID"] = str(domain)
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        os.environ.pop("ROS_LOCALHOST_ONLY", None)
        return domain
    raise RuntimeError(f"no free ROS domain id in {first}..{last}")


def release_ros_domain() -> None:
    """Give up the reserved domain (e.g. to try another one); the next reservation picks anew."""
    global _LOCK
    if _LOCK is not None:
        _LOCK.close()
        _LOCK = None


def domain_lock_fds() -> tuple[int, ...]:
    """Descriptor of this process's domain lock, for ``subprocess.Popen(pass_fds=...)`` of the
    processes that join the domain (() when none is reserved, e.g. an explicit --domain). The
    children keep the lock file open, so the domain is not handed to another run before the last
    of them has exited (flock: one lock per open file description, released at its last close)."""
    return () if _LOCK is None else (_LOCK.fileno(),)


PR_SET_PDEATHSIG = 1  # linux/prctl.h


def die_with_parent(signum: int = 15) -> None:
    """In a child process (subprocess preexec_fn): receive `signum` (SIGTERM: a clean shutdown,
    bag closed) when the parent dies by any signal, SIGKILL included (prctl PR_SET_PDEATHSIG,
    kept across exec). When the parent is already gone (its death raced this call) the signal is
    sent at once. No-op off Linux."""
    import ctypes
    import signal as _signal
    import sys

    if not sys.platform.startswith("linux"):
        return
    parent = os.getppid()
    libc = ctypes.CDLL(None, use_errno=True)
    libc.prctl(PR_SET_PDEATHSIG, _signal.Signals(signum), 0, 0, 0)
    if os.getppid() != parent:
        os.kill(os.getpid(), signum)


RUN_DOMAINS = (201, 232)  # cdpr run's own domains (tests use 11..100, benchmarks 120..200)
PROFILE_VARIABLES = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")


def loopback_profile() -> str:
    """Path of the bundled Fast DDS profile that keeps every socket on 127.0.0.1."""
    from importlib import resources

    return str(resources.files("cdpr_common") / "config" / "fastdds_loopback.xml")


def run_environment(domain: int | None = None, network: str = "localhost", base: dict | None = None) -> dict[str, str]:
    """Environment of the nodes of one `cdpr run` (issue 17: runs never see each other).

    domain: ROS_DOMAIN_ID to use (None = reserve a free one of RUN_DOMAINS for the life of this
    process). network "localhost" (default): with rmw_fastrtps_cpp, the bundled loopback profile
    (UDP on 127.0.0.1 and shared memory only, unicast discovery on 127.0.0.1) unless the caller
    set a profile file of its own, and ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET, because with LOCALHOST
    rmw_fastrtps replaces the profile's transports by its own set, which binds 0.0.0.0 and every
    interface (measured: sockets on 192.0.2.2 with LOCALHOST alone); with another RMW,
    LOCALHOST. network "subnet": multi-host runs, the caller's environment as it is (its own
    profile, discovery range or static peers)."""
    env = dict(os.environ if base is None else base)
    if domain is None:
        release_ros_domain()
        domain = reserve_ros_domain(*RUN_DOMAINS, random_start=True)
    if not 0 <= int(domain) <= 232:
        raise ValueError(f"--domain: must be a ROS domain id in 0..232, got {domain}")
    env["ROS_DOMAIN_ID"] = str(int(domain))
    if network == "subnet":
        return env
    if network != "localhost":
        raise ValueError(f"--network: must be localhost or subnet, got '{network}'")
    env.pop("ROS_LOCALHOST_ONLY", None)
    own_profile = any(env.get(v) for v in PROFILE_VARIABLES)
    if env.get("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp") == "rmw_fastrtps_cpp" and not own_profile:
        for variable in PROFILE_VARIABLES:
            env[variable] = loopback_profile()
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SUBNET"  # the profile decides (loopback only)
    else:
        env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    return env


def wide_localhost_environment(env: dict[str, str]) -> dict[str, str]:
    """``env`` for a short-lived participant that must see the whole graph of a LOCALHOST domain
    (``cdpr node list``): with rmw_fastrtps_cpp, ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and no
    profile of the caller's, the bundled profile fastdds_localhost_wide.xml (LOCALHOST's
    transports, but 120 participant ports probed on 127.0.0.1 instead of rmw_fastrtps's 32) with
    the range SYSTEM_DEFAULT, so that rmw_fastrtps applies the profile as it is. Else ``env``
    unchanged. rmw_fastrtps (participant.cpp) probes the ports of participant ids 0..31 only: a
    participant of id 32 or more (a domain with more than 32 participants on the host, e.g. one
    that a test process crowds) is reached by nobody, and announces itself to ids 0..31 only, so
    a listing that itself got an id of 32 or more never discovers it."""
    env = dict(env)
    own_profile = any(env.get(v) for v in PROFILE_VARIABLES)
    fastrtps = env.get("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp") == "rmw_fastrtps_cpp"
    if env.get("ROS_AUTOMATIC_DISCOVERY_RANGE") != "LOCALHOST" or own_profile or not fastrtps:
        return env
    from importlib import resources

    profile = str(resources.files("cdpr_common") / "config" / "fastdds_localhost_wide.xml")
    for variable in PROFILE_VARIABLES:
        env[variable] = profile
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SYSTEM_DEFAULT"
    return env
