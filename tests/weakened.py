"""Run a Python command on a machine that lacks a sandbox layer, for real: `python tests/weakened.py
LAYER -- ARGS...` takes the layer away from this process and everything it starts, then execs
`python ARGS...`.

- netns: CAP_SYS_ADMIN leaves the capability bounding set (root without it cannot unshare a network
  namespace, as on a machine where the search runs as an ordinary user);
- landlock: a seccomp filter answers the Landlock system calls with ENOSYS (a kernel without it).
"""

from __future__ import annotations

import ctypes
import errno
import os
import sys

PR_CAPBSET_DROP = 24
CAP_SYS_ADMIN = 21
LANDLOCK_SYSCALLS = ("landlock_create_ruleset", "landlock_add_rule", "landlock_restrict_self")


def drop_network_namespaces() -> None:
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(PR_CAPBSET_DROP, CAP_SYS_ADMIN, 0, 0, 0) != 0:
        raise OSError(ctypes.get_errno(), "prctl(PR_CAPBSET_DROP, CAP_SYS_ADMIN)")


def deny_landlock() -> None:
    import pyseccomp as seccomp

    rules = seccomp.SyscallFilter(defaction=seccomp.ALLOW)
    for name in LANDLOCK_SYSCALLS:
        rules.add_rule(seccomp.ERRNO(errno.ENOSYS), name)
    rules.load()


WEAKEN = {"netns": drop_network_namespaces, "landlock": deny_landlock}


def main(argv: list[str]) -> None:
    separator = argv.index("--")
    for layer in argv[1:separator]:
        WEAKEN[layer]()
    os.execv(sys.executable, [sys.executable, *argv[separator + 1 :]])


if __name__ == "__main__":
    main(sys.argv)
