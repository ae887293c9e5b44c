"""Operating-system layer of the sandbox, applied by the policy process to itself before it loads code.

Layers, each reported as on, off or unavailable (with the reason); `evo_aor.sandbox.layers` requires
them all unless the user accepts a weaker set:
- rlimits: address space, file size, open files, CPU seconds, no core dumps;
- netns: an empty network namespace (no interfaces but a downed loopback);
- landlock: read-only access to the Python installation and the package, no writes anywhere;
- seccomp: no sockets, no exec, no fork (threads only), no ptrace or cross-process memory access,
  no signals to other processes, no limit raising, no mounts, namespaces, modules or metadata changes;
- env: the environment holds nothing but what `secrets.clean_environment` gives (checked, not set).
The process also never sees the simulator: that lives in its parent, which hands over only
proprioception and rendered frames.
"""

from __future__ import annotations

import ctypes
import errno
import os
import resource
import signal
import sys
from dataclasses import dataclass
from pathlib import Path

from evo_aor.secrets import clean_environment, is_secret_name


def _native_modules() -> tuple[object | None, object | None]:
    """landlock and pyseccomp, imported only by the process about to jail itself: both find their
    native libraries at import (pyseccomp even runs gcc), so before any layer closes, and never in a
    search process, whose environment may still hold a key. A missing one makes its layer
    "unavailable", not the process fail."""
    try:
        import landlock
    except ImportError:  # pragma: no cover - depends on the machine
        landlock = None
    try:
        import pyseccomp as seccomp
    except (ImportError, OSError):  # pragma: no cover
        seccomp = None
    return landlock, seccomp


CLONE_NEWNET = 0x40000000
PR_SET_PDEATHSIG = 1
CLONE_THREAD = 0x00010000

_DENIED_SYSCALLS = (
    "socket",
    "socketpair",
    "connect",
    "bind",
    "listen",
    "accept",
    "accept4",
    "execve",
    "execveat",
    "fork",
    "vfork",
    "ptrace",
    "process_vm_readv",
    "process_vm_writev",
    "mount",
    "umount2",
    "pivot_root",
    "chroot",
    "unshare",
    "setns",
    "bpf",
    "perf_event_open",
    "kexec_load",
    "kexec_file_load",
    "init_module",
    "finit_module",
    "delete_module",
    "reboot",
    "swapon",
    "swapoff",
    "sethostname",
    "setdomainname",
    "iopl",
    "ioperm",
    "open_by_handle_at",
    "name_to_handle_at",
    "userfaultfd",
    "keyctl",
    "add_key",
    "request_key",
    "setrlimit",
    "prlimit64",
    "chmod",
    "fchmod",
    "fchmodat",
    "chown",
    "fchown",
    "lchown",
    "fchownat",
    "setxattr",
    "lsetxattr",
    "fsetxattr",
    "removexattr",
    "lremovexattr",
    "fremovexattr",
    "settimeofday",
    "clock_settime",
    "adjtimex",
    "syslog",
    "acct",
    "quotactl",
    "mknod",
    "mknodat",
    "personality",
    "seccomp",
    "setuid",
    "setgid",
    "setreuid",
    "setregid",
    "setresuid",
    "setresgid",
    "capset",
    "tkill",
    "rt_sigqueueinfo",
    "rt_tgsigqueueinfo",
    "pidfd_open",
    "pidfd_send_signal",
    "pidfd_getfd",
    "memfd_create",
    "io_uring_setup",
)


@dataclass(frozen=True)
class JailLimits:
    """Resource limits of one policy process."""

    memory_mb: int = 3072  # address space; numpy + cv2 alone reserve about 1 GB of it
    cpu_seconds: int = 900
    max_file_bytes: int = 1 << 20  # the only writable file is its inherited stderr log
    max_open_files: int = 64
    network_namespace: bool = True
    landlock: bool = True
    seccomp: bool = True


def readable_paths() -> list[str]:
    """What the policy process may read after the jail closes: Python, its libraries, this package.
    Other `sys.path` entries (the working directory a `-m` run puts first, a checkout on PYTHONPATH)
    are left out: they may hold anything, results and keys included."""
    package_root = Path(__file__).resolve().parents[1]
    prefixes = {sys.prefix, sys.base_prefix, sys.exec_prefix}
    candidates = prefixes | {
        str(package_root),
        "/usr/lib",
        "/lib",
        "/lib64",
        "/usr/lib64",
        "/dev/null",
        "/dev/urandom",
    }
    candidates.update(p for p in sys.path if p and os.path.isdir(p) and _library_dir(Path(p), prefixes))
    return sorted(p for p in candidates if os.path.exists(p))


def _library_dir(path: Path, prefixes: set[str]) -> bool:
    """A directory of installed libraries: inside a Python prefix, or a site-packages folder."""
    path = path.resolve()
    if path.name in ("site-packages", "dist-packages"):
        return True
    roots = {Path(prefix).resolve() for prefix in prefixes} - {Path("/")}
    return any(path.is_relative_to(root) for root in roots)


def die_with_parent() -> None:
    """SIGKILL this process when the thread that started it ends: a worker the watchdog kills (or
    that dies) takes its policy process with it instead of leaving a program running unobserved."""
    parent = os.getppid()
    ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    if os.getppid() != parent:  # it was gone before the request took effect
        os._exit(1)


def apply_jail(limits: JailLimits) -> dict[str, str]:
    """Close the process in; returns {layer: "on" | "off" | "unavailable: why"} for every layer."""
    landlock, seccomp = _native_modules()
    environment = _check_environment()  # first: Landlock closes /proc/self/environ
    report = {"rlimits": _apply_rlimits(limits)}
    report["netns"] = _enter_network_namespace() if limits.network_namespace else "off"
    report["landlock"] = _apply_landlock(landlock) if limits.landlock else "off"
    report["seccomp"] = _apply_seccomp(seccomp) if limits.seccomp else "off"
    report["env"] = environment
    return report


def _apply_rlimits(limits: JailLimits) -> str:
    # A write past the size cap must fail with EFBIG instead of killing the process.
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    memory = limits.memory_mb * 1024 * 1024
    try:
        for which, value in (
            (resource.RLIMIT_AS, memory),
            (resource.RLIMIT_FSIZE, limits.max_file_bytes),
            (resource.RLIMIT_NOFILE, limits.max_open_files),
            (resource.RLIMIT_CPU, limits.cpu_seconds),
            (resource.RLIMIT_CORE, 0),
        ):
            _, hard = resource.getrlimit(which)
            value = value if hard == resource.RLIM_INFINITY else min(value, hard)  # tighter is fine
            resource.setrlimit(which, (value, value))
    except (OSError, ValueError) as error:
        return f"unavailable: setrlimit: {error}"
    return "on"


def _enter_network_namespace() -> str:
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.unshare(CLONE_NEWNET) != 0:
        reason = os.strerror(ctypes.get_errno())
        ctypes.set_errno(0)  # the landlock package reads a stale errno as its own failure
        return f"unavailable: unshare(CLONE_NEWNET): {reason}"
    return "on"


def _apply_landlock(landlock) -> str:
    if landlock is None:
        return "unavailable: the landlock package is not installed"
    ctypes.set_errno(0)  # it checks errno, not return values: an earlier failure must not count
    try:
        read_only = landlock.FSAccess.READ_FILE | landlock.FSAccess.READ_DIR | landlock.FSAccess.EXECUTE
        ruleset = landlock.Ruleset()
        for path in readable_paths():
            access = read_only if os.path.isdir(path) else landlock.FSAccess.READ_FILE
            ruleset.allow(path, rules=access)
        ruleset.apply()
    except Exception as error:  # kernel without Landlock, or the package missing
        return f"unavailable: {type(error).__name__}: {error}".splitlines()[0]
    return "on"


def _apply_seccomp(seccomp) -> str:
    if seccomp is None:
        return "unavailable: pyseccomp or libseccomp is not installed"
    try:
        rules = seccomp.SyscallFilter(defaction=seccomp.ALLOW)
        rules.set_attr(seccomp.Attr.CTL_TSYNC, 1)  # every thread, including numpy's
        denied = seccomp.ERRNO(errno.EPERM)
        for name in _DENIED_SYSCALLS:
            try:
                rules.add_rule(denied, name)
            except (OSError, ValueError):  # not a syscall on this architecture
                continue
        # Threads are allowed (clone with CLONE_THREAD); new processes are not. clone3 hides its flags
        # in memory, so it answers ENOSYS and glibc falls back to clone.
        rules.add_rule(denied, "clone", seccomp.Arg(0, seccomp.MASKED_EQ, CLONE_THREAD, 0))
        rules.add_rule(seccomp.ERRNO(errno.ENOSYS), "clone3")
        own_pid = os.getpid()
        rules.add_rule(denied, "kill", seccomp.Arg(0, seccomp.NE, own_pid))
        rules.add_rule(denied, "tgkill", seccomp.Arg(0, seccomp.NE, own_pid))
        rules.load()
    except Exception as error:  # no libseccomp, a kernel without seccomp, a filter it refuses
        return f"unavailable: seccomp: {type(error).__name__}: {error}".splitlines()[0]
    return "on"


def _check_environment() -> str:
    """The process was started with `clean_environment` (its environment block at exec, as the
    kernel kept it, holds nothing else) and holds no secret-looking name now. Libraries imported
    since may have set variables of their own (cv2 sets QT_QPA_*): they are not inherited."""
    expected = set(clean_environment(""))
    try:
        with open("/proc/self/environ", "rb") as block:
            started_with = {entry.split(b"=", 1)[0].decode("utf-8", "replace") for entry in block.read().split(b"\0")}
    except OSError as error:
        return f"unavailable: cannot read the environment block: {error}"
    started_with.discard("")
    extra = sorted((started_with - expected) | {name for name in os.environ if is_secret_name(name)})
    if extra:
        return f"unavailable: the environment holds {len(extra)} inherited variable(s): {', '.join(extra[:5])}"
    return "on"
