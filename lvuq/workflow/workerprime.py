"""A study's model built and primed once, in the fork server of the workers, before they are forked.

``lvuq run STUDY`` on a local cluster of its own starts the workers' fork
server (:mod:`lvuq.sweep.workerfork`) as its first step, and names the study
file to it in the environment variable :data:`VARIABLE` (:func:`ask`). After
its imports, the server reads the study and does what each worker's warm-up
would do (:func:`lvuq.sweep.warmup.warm_up`): it prepares the model (for the
LV: mesh, fibers, FE space, compiled kernels loaded, linear-solver set-up)
and solves the nominal problem, with the derivatives that start the
first-order warm starts. The workers forked from it then begin with that
state, copy-on-write; their own warm-up finds the model built and primed.
The work is done once on one core instead of once per worker on all of
them, while the driver still checks the study and prepares the store.

The server starts no thread doing this (a fork of a process with threads is
not safe): the study file is read, the model built and solved, nothing else.
Only what a kind says may be is primed
(:meth:`lvuq.models.base.ModelKind.primed_before_fork`: lvuq's LV model
without a user's QoI function): a user's module may start threads when it is
imported, and each worker imports it after its fork, as before.
Nothing here may fail the fork server or change a result: a study that does
not load, or a model that does not build, is skipped without a word, and
each worker's warm-up then does the work (or reports what is wrong). The
state is what the worker's warm-up would have built from the same study file.
"""

from __future__ import annotations

import json
import logging
import os
import warnings

__all__ = ["VARIABLE", "ask", "primed"]

#: The environment variable that names the study to prime to the fork server while it starts (JSON:
#: ``{"study": path, "store": path}``); the server removes it from its environment.
VARIABLE = "LVUQ_PRIME_STUDY"

#: What the fork server did (the warm-up's document), or None: nothing asked, or nothing done.
primed: dict | None = None


def ask(study: str, store: str | None) -> dict[str, str]:
    """The environment entry that asks the fork server to prime the model of ``study``, to set while it starts."""
    return {VARIABLE: json.dumps({"study": str(study), "store": str(store or "")})}


def _prime(request: str) -> dict | None:
    from pathlib import Path

    from lvuq.models import get_kind, prepared
    from lvuq.models.base import for_any_thread
    from lvuq.sweep.models import task_spec
    from lvuq.workflow.run import default_store
    from lvuq.workflow.studyfile import load_study

    asked = json.loads(request)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        logging.disable(logging.CRITICAL)  # the server has no log handlers: Python's last resort would print
        try:
            study = load_study(Path(asked["study"]))
            store = Path(asked["store"]).resolve() if asked.get("store") else default_store(study.path)
            task = task_spec(study, store, 0)
            if not get_kind(task["model"]).primed_before_fork(task):
                return None
            with for_any_thread():  # the state goes to the thread of the worker that runs its tasks
                kind, state = prepared(task)
                return {"model": task["model"], **kind.warm_up(state, task)}
        finally:
            logging.disable(logging.NOTSET)


def _in_fork_server() -> bool:
    from lvuq.sweep.workerimports import IN_FORK_SERVER

    return IN_FORK_SERVER


_request = os.environ.pop(VARIABLE, None)
if _request and _in_fork_server():
    try:
        primed = _prime(_request)
    except BaseException:  # noqa: BLE001 - never the fork server's failure: the workers warm up themselves
        primed = None
