"""Worker pools and process actors, with real processes killed by real signals."""

from __future__ import annotations

import asyncio
import os
import signal
import time
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any, TypeVar

import pytest

from icocal.daemon.workers import (
    JobTimeoutError,
    ProcessActor,
    WorkerClosedError,
    WorkerCrashedError,
    WorkerPool,
)
from icocal.daemon.workers.child import WORKER_NICENESS
from tests.daemon import workloads
from tests.daemon.workloads import RunningTotal
from tests.support.processes import process_gone

T = TypeVar("T")


def run(main: Callable[[], Awaitable[T]]) -> T:
    return asyncio.run(asyncio.wait_for(main(), 30))


async def wait_until(condition: Callable[[], bool], timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError("condition not met in time")
        await asyncio.sleep(0.01)


def pids_in(path: Path) -> list[int]:
    return [int(line) for line in path.read_text().split()] if path.exists() else []


def test_results_and_job_exceptions_come_back_as_themselves() -> None:
    async def main() -> None:
        async with WorkerPool(2) as pool:
            assert await pool.run(workloads.square_sum, [1.0, 2.0, 3.0]) == 14.0
            with pytest.raises(ValueError, match="bad input") as info:
                await pool.run(workloads.raise_value_error, "bad input")
            assert any("raised in worker process" in n for n in info.value.__notes__)
            with pytest.raises(TypeError, match="cannot be pickled"):
                await pool.run(workloads.return_unpicklable)
            with pytest.raises(AttributeError, match="pickle"):
                await pool.run(lambda: 1)
            worker_pids = {await pool.run(workloads.worker_pid) for _ in range(4)}
            assert worker_pids <= set(pool.pids) and os.getpid() not in worker_pids
            assert pool.restarts == 0  # none of that harmed a worker

    run(main)


def test_workers_run_below_the_daemon_s_priority() -> None:
    # Fits are batch work and queue behind acquisition (workers/child.py).
    async def main() -> None:
        async with WorkerPool(1) as pool:
            niceness = await pool.run(workloads.own_niceness)
        assert niceness == min(19, os.getpriority(os.PRIO_PROCESS, 0) + WORKER_NICENESS)

    run(main)


def test_a_job_whose_worker_is_killed_is_retried_once(tmp_path: Path) -> None:
    pid_file, gate = tmp_path / "pids", tmp_path / "gate"

    async def main() -> None:
        async with WorkerPool(1) as pool:
            job = asyncio.create_task(
                pool.run(workloads.report_pid_then_wait, str(pid_file), str(gate), 42)
            )
            await wait_until(lambda: len(pids_in(pid_file)) == 1)
            first = pids_in(pid_file)[0]
            os.kill(first, signal.SIGKILL)
            await wait_until(lambda: len(pids_in(pid_file)) == 2)  # the retry has started
            gate.touch()
            assert await job == 42
            second = pids_in(pid_file)[1]
            assert second != first
            assert pool.restarts == 1
            assert pool.pids == [second]
            await wait_until(lambda: process_gone(first))

    run(main)


def test_a_job_whose_worker_dies_twice_fails_naming_the_signal(tmp_path: Path) -> None:
    pid_file, gate = tmp_path / "pids", tmp_path / "gate"  # the gate never opens

    async def main() -> None:
        async with WorkerPool(1) as pool:
            job = asyncio.create_task(
                pool.run(workloads.report_pid_then_wait, str(pid_file), str(gate), 42)
            )
            for attempt in (1, 2):
                await wait_until(lambda n=attempt: len(pids_in(pid_file)) == n)  # type: ignore[misc]
                os.kill(pids_in(pid_file)[-1], signal.SIGKILL)
            with pytest.raises(WorkerCrashedError) as info:
                await job
            error = info.value
            assert error.attempts == 2
            assert error.exitcode == -signal.SIGKILL
            assert error.signal is signal.SIGKILL
            assert "SIGKILL" in str(error) and "report_pid_then_wait" in str(error)
            # The pool replaced both workers and still works.
            assert await pool.run(workloads.square_sum, [2.0]) == 4.0
            assert pool.restarts == 2

    run(main)


@pytest.mark.parametrize(
    ("job", "reason"),
    [
        (lambda: (workloads.exit_with, 3), "exited with code 3"),
        (lambda: (workloads.segfault_self,), "killed by SIGSEGV"),
    ],
)
def test_the_failure_reason_names_exit_code_or_signal(
    job: Callable[[], tuple[object, ...]], reason: str
) -> None:
    fn, *args = job()

    async def main() -> None:
        async with WorkerPool(1) as pool:
            with pytest.raises(WorkerCrashedError, match=reason):
                await pool.run(fn, *args)  # type: ignore[arg-type]

    run(main)


def test_a_job_past_its_timeout_is_killed_and_the_pool_recovers(tmp_path: Path) -> None:
    pid_file = tmp_path / "pids"

    async def main() -> None:
        async with WorkerPool(1, job_timeout_s=0.3) as pool:
            # The pool's only worker takes the job; read here because on a loaded machine
            # the job can time out before it has written its pid.
            (victim,) = pool.pids
            started = time.monotonic()
            with pytest.raises(JobTimeoutError, match=r"longer than 0\.3 s") as info:
                await pool.run(workloads.report_pid_then_sleep, str(pid_file), 30.0, 1)
            assert time.monotonic() - started < 2.0
            assert info.value.timeout_s == 0.3
            await wait_until(lambda: process_gone(victim))
            assert await pool.run(workloads.square_sum, [3.0], timeout_s=10) == 9.0
            assert pool.restarts == 1

    run(main)


def test_cancelling_the_caller_kills_the_job(tmp_path: Path) -> None:
    pid_file = tmp_path / "pids"

    async def main() -> None:
        async with WorkerPool(1) as pool:
            job = asyncio.create_task(
                pool.run(workloads.report_pid_then_sleep, str(pid_file), 30.0, 1)
            )
            await wait_until(lambda: len(pids_in(pid_file)) == 1)
            job.cancel()
            with pytest.raises(asyncio.CancelledError):
                await job
            await wait_until(lambda: process_gone(pids_in(pid_file)[0]))
            assert await pool.run(workloads.square_sum, [1.0]) == 1.0

    run(main)


def test_the_event_loop_keeps_running_while_jobs_do(tmp_path: Path) -> None:
    pid_file, gate = tmp_path / "pids", tmp_path / "gate"

    async def main() -> None:
        async with WorkerPool(2) as pool:
            jobs = asyncio.gather(
                *(pool.run(workloads.report_pid_then_wait, str(pid_file), str(gate), i)
                  for i in range(4))
            )  # fmt: skip
            # Both workers hold a job that waits for the gate, and only this loop opens
            # it: the jobs can finish only if the loop runs while they do.
            await wait_until(lambda: len(pids_in(pid_file)) == 2)
            gate.touch()
            assert await jobs == [0, 1, 2, 3]

    run(main)


def test_shutdown_stops_busy_and_idle_workers_and_leaves_no_processes(tmp_path: Path) -> None:
    pid_file = tmp_path / "pids"

    async def main() -> None:
        pool = WorkerPool(2)
        await pool.start()
        pids = pool.pids
        assert len(pids) == 2
        busy = asyncio.create_task(
            pool.run(workloads.report_pid_then_sleep, str(pid_file), 30.0, 1)
        )
        await wait_until(lambda: len(pids_in(pid_file)) == 1)
        started = time.monotonic()
        await pool.aclose(grace_s=0.5)
        # The busy worker ignores the polite request, so this took SIGTERM, not 30 s.
        assert time.monotonic() - started < 3.0
        with pytest.raises(WorkerClosedError):
            await busy
        with pytest.raises(WorkerClosedError):
            await pool.run(workloads.square_sum, [1.0])
        assert all(process_gone(pid) for pid in pids)

    run(main)


def test_actor_state_survives_a_killed_child_through_snapshot_and_replay() -> None:
    async def main() -> None:
        async with ProcessActor(RunningTotal(), snapshot_every=3) as actor:
            results = [await actor.call(RunningTotal.add, i) for i in range(1, 8)]
            assert results == [1, 3, 6, 10, 15, 21, 28]
            first = actor.pid
            assert first is not None and first != os.getpid()
            os.kill(first, signal.SIGKILL)
            await wait_until(lambda: process_gone(first))
            # Snapshot after call 6, call 7 replayed, then this call: exact state.
            assert await actor.call(RunningTotal.add, 100) == 128
            assert actor.restarts == 1
            assert actor.pid not in (None, first)
            assert await actor.call(RunningTotal.state) == (128, 8)

    run(main)


def test_actor_call_interrupted_by_a_kill_is_retried_once_without_double_counting(
    tmp_path: Path,
) -> None:
    pid_file, gate = tmp_path / "pids", tmp_path / "gate"

    async def main() -> None:
        async with ProcessActor(RunningTotal(), snapshot_every=2) as actor:
            for i in range(5):
                await actor.call(RunningTotal.add, i)  # total 10, snapshot after 4 calls
            victim = actor.pid
            assert victim is not None
            call = asyncio.create_task(
                actor.call(RunningTotal.add_when_released, 5, str(pid_file), str(gate))
            )
            await wait_until(lambda: pids_in(pid_file) == [victim])  # the call is running
            os.kill(victim, signal.SIGKILL)
            await wait_until(lambda: len(pids_in(pid_file)) == 2)  # retried in a new child
            gate.touch()
            assert await call == 15
            assert await actor.call(RunningTotal.state) == (15, 6)
            assert actor.restarts == 1

    run(main)


def test_actor_dying_twice_in_one_call_fails_naming_the_signal(tmp_path: Path) -> None:
    pid_file, gate = tmp_path / "pids", tmp_path / "gate"  # the gate never opens

    async def main() -> None:
        async with ProcessActor(RunningTotal()) as actor:
            first = actor.pid
            assert first is not None
            call = asyncio.create_task(
                actor.call(RunningTotal.add_when_released, 1, str(pid_file), str(gate))
            )
            await wait_until(lambda: pids_in(pid_file) == [first])
            os.kill(first, signal.SIGKILL)
            await wait_until(lambda: len(pids_in(pid_file)) == 2)  # the retry is running
            second = pids_in(pid_file)[1]
            assert second == actor.pid
            os.kill(second, signal.SIGKILL)
            with pytest.raises(WorkerCrashedError, match="killed by SIGKILL") as info:
                await call
            assert info.value.attempts == 2

    run(main)


def test_actor_errors_come_back_without_killing_it() -> None:
    async def main() -> None:
        async with ProcessActor(RunningTotal(), snapshot_every=4) as actor:
            pid = actor.pid
            with pytest.raises(KeyError, match="no such thing"):
                await actor.call(RunningTotal.fail)
            assert await actor.call(RunningTotal.add, 3) == 3  # the same child answers on
            assert actor.pid == pid and actor.restarts == 0
        assert pid is not None
        await wait_until(lambda: process_gone(pid))

    run(main)


def test_only_the_hosted_class_s_own_methods_can_be_called() -> None:
    async def main() -> None:
        async with ProcessActor(RunningTotal()) as actor:
            # Only the name crosses the pipe: a function of another class would run the
            # hosted object's method of the same name.
            with pytest.raises(TypeError, match="not a method of RunningTotal"):
                await actor.call(Impostor.add, 1)  # type: ignore[arg-type]
            assert await actor.call(RunningTotal.add, 1) == 1

    run(main)


class Impostor:
    def add(self, x: int) -> int:
        return -x


def test_an_actor_left_by_an_error_kills_its_child_instead_of_waiting() -> None:
    async def main() -> tuple[int, float, int | None]:
        actor = ProcessActor(RunningTotal())
        pid, started = 0, 0.0
        with pytest.raises(RuntimeError, match="collection failed"):
            async with actor:
                # The child would now take 30 s to exit if asked politely (and 5 s of
                # grace before a SIGTERM); a session left by a cancel must not wait that.
                await actor.call(RunningTotal.linger, 30.0)
                pid = actor.pid or 0
                started = time.monotonic()
                raise RuntimeError("collection failed")
        assert actor._child is not None
        return pid, time.monotonic() - started, actor._child.exitcode

    pid, closing_s, exitcode = run(main)
    assert closing_s < 2.0
    assert exitcode == -signal.SIGKILL
    assert process_gone(pid)


def test_an_actor_closed_normally_still_stops_its_child_politely() -> None:
    async def main() -> tuple[int, int | None]:
        actor = ProcessActor(RunningTotal())
        async with actor:
            assert await actor.call(RunningTotal.add, 2) == 2
            pid = actor.pid or 0
        assert actor._child is not None
        return pid, actor._child.exitcode

    pid, exitcode = run(main)
    assert exitcode == 0  # it left on its own when asked, not by a signal
    assert process_gone(pid)


def test_a_cancel_during_a_polite_close_kills_the_child(tmp_path: Path) -> None:
    stopping = tmp_path / "stopping"

    async def main() -> tuple[int, int | None]:
        actor = ProcessActor(RunningTotal())
        await actor.start()
        # A polite stop now waits for this thread, which says when the stop has begun.
        await actor.call(RunningTotal.linger, 30.0, str(stopping))
        pid = actor.pid or 0
        closing = asyncio.create_task(actor.aclose(grace_s=20.0))
        await wait_until(stopping.exists)  # the child was asked to exit and is waiting
        closing.cancel()
        with pytest.raises(asyncio.CancelledError):
            await closing
        # A second close at once (as a pool's at shutdown) still works and reaps it.
        await actor.aclose()
        assert process_gone(pid)
        assert actor._child is not None
        return pid, actor._child.exitcode

    pid, exitcode = run(main)
    assert exitcode == -signal.SIGKILL
    assert process_gone(pid)


class RefusesToPickle:
    """An argument whose pickling fails with an OSError, as a half-open file would."""

    def __reduce__(self) -> Any:
        raise FileNotFoundError("the capture file went away")


def test_an_argument_that_fails_to_pickle_raises_instead_of_hanging() -> None:
    # A pickling OSError once looked like a dead pipe: nothing was sent, the child
    # lived on, and the call waited for a reply that could never come.
    async def main() -> None:
        async with ProcessActor(RunningTotal()) as actor:
            with pytest.raises(FileNotFoundError, match="capture file"):
                await actor.call(RunningTotal.add, RefusesToPickle())
            assert await actor.call(RunningTotal.add, 3) == 3  # the same child answers on
        async with WorkerPool(1) as pool:
            with pytest.raises(FileNotFoundError, match="capture file"):
                await pool.run(workloads.square_sum, RefusesToPickle())
            assert await pool.run(workloads.square_sum, [1.0, 2.0]) == 5.0

    run(main)


def test_a_cancel_that_arrives_with_the_reply_still_cancels_the_call(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # On Python 3.11, asyncio.wait_for returned the result when the cancel came after
    # the reply had arrived but before the caller resumed; a cancelled session then
    # went on collecting. The real child answers; the cancel follows its reply at once.
    async def main() -> tuple[str, int]:
        # With a call time-out, as the session's segmenter has (wait_for with none was
        # a plain await).
        async with ProcessActor(RunningTotal(), call_timeout_s=10.0) as actor:
            channel = actor._child
            assert channel is not None
            caller: asyncio.Task[Any] | None = None
            resolve = channel._resolve

            def resolve_then_cancel(request_id: int, reply: Any) -> None:
                resolve(request_id, reply)
                if caller is not None:
                    caller.cancel()

            monkeypatch.setattr(channel, "_resolve", resolve_then_cancel)
            caller = asyncio.create_task(actor.call(RunningTotal.add, 1))
            try:
                await caller
                outcome = "cancel lost"
            except asyncio.CancelledError:
                outcome = "cancelled"
            caller = None
            # A cancelled call's child is killed (it may have half-changed the object)
            # and restarts from its snapshot, without the cancelled add.
            return outcome, await actor.call(RunningTotal.add, 0)

    assert run(main) == ("cancelled", 0)
