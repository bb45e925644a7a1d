"""The multiprocessing context every worker process comes from."""

from __future__ import annotations

import importlib
import logging
import multiprocessing
from collections.abc import Sequence
from multiprocessing.context import BaseContext

log = logging.getLogger(__name__)

# Imported once in the fork server, so each worker starts with them already loaded
# (numpy + scipy take most of a second to import on a Pi-class CPU).
DEFAULT_PRELOAD: tuple[str, ...] = ("numpy", "scipy.linalg", "scipy.optimize")


def worker_context(preload: Sequence[str] = DEFAULT_PRELOAD) -> BaseContext:
    """forkserver with `preload` where available, else spawn; never fork.

    The preload list only takes effect if the fork server is not running yet (it
    is one per parent process). Modules are imported here first: the fork server
    ignores ImportError but dies on any other import failure, so a module that
    does not import cleanly in the parent is left out.
    """
    if "forkserver" not in multiprocessing.get_all_start_methods():
        return multiprocessing.get_context("spawn")
    usable = []
    for name in preload:
        try:
            importlib.import_module(name)
        except Exception as exc:
            log.warning("not preloading %s in workers: %s", name, exc)
            continue
        usable.append(name)
    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload(usable)
    return context
