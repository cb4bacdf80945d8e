"""torchcap.parallel: pieces here and as (stand-in) Ray tasks; the Ray error and address rules."""

from __future__ import annotations

from typing import Any

import pytest

from torchcap.errors import ConfigError, TorchcapError
from torchcap.parallel import (
    Executor,
    Pieces,
    RayExecutor,
    open_executor,
    run_piece,
    task_error,
)


def _square_plus(item: int, offset: int) -> int:
    return item * item + offset


def test_pieces_are_made_on_demand() -> None:
    made: list[int] = []

    def make(i: int) -> int:
        made.append(i)
        return 10 * i

    p = Pieces(3, make)
    assert len(p) == 3 and made == []
    assert p[1] == 10 and p[-1] == 20 and made == [1, 2]
    with pytest.raises(IndexError):
        p[3]
    with pytest.raises(TypeError):
        p["a"]  # type: ignore[index]
    assert list(Pieces(0, make)) == []


def test_local_executor_runs_in_order_and_reports_each() -> None:
    seen: list[tuple[int, int]] = []
    ex = Executor()
    out = ex.map(_square_plus, [1, 2, 3], (5,), on_result=lambda i, r: seen.append((i, r)))
    assert out == [6, 9, 14] and seen == [(0, 6), (1, 9), (2, 14)]
    assert ex.tasks == 3 and ex.seconds >= 0 and ex.name == "local"
    assert ex.describe() == "in this process"


def test_local_executor_raises_the_pieces_error() -> None:
    def bad(item: int) -> int:
        if item == 1:
            raise TorchcapError("piece one is bad")
        return item

    with pytest.raises(TorchcapError, match="piece one is bad"):
        Executor().map(bad, [0, 1, 2])


class _Ref:
    def __init__(self, value: Any = None, error: Exception | None = None) -> None:
        self.value, self.error = value, error


class _FakeRay:
    """A stand-in for the ray module: runs each task when it is waited for, in reverse order."""

    def __init__(self, fail: dict[int, Exception] | None = None, cpus: float = 4.0) -> None:
        self.fail = fail or {}
        self.cpus = cpus
        self.puts: list[Any] = []
        self.submitted = 0
        self.max_pending = 0
        self.pending: list[_Ref] = []
        self.cancelled: list[_Ref] = []
        self.remote_options: dict[str, Any] = {}

    def cluster_resources(self) -> dict[str, float]:
        return {"CPU": self.cpus}

    def put(self, obj: Any) -> _Ref:
        self.puts.append(obj)
        return _Ref(obj)

    def remote(self, **options: Any) -> Any:
        self.remote_options = options
        fake = self

        def wrap(fn: Any) -> Any:
            class Remote:
                @staticmethod
                def remote(*args: Any) -> _Ref:
                    args = tuple(a.value if isinstance(a, _Ref) else a for a in args)
                    k = fake.submitted
                    fake.submitted += 1
                    if k in fake.fail:
                        ref = _Ref(error=fake.fail[k])
                    else:
                        ref = _Ref(fn(*args))
                    fake.pending.append(ref)
                    fake.max_pending = max(fake.max_pending, len(fake.pending))
                    return ref

            return Remote

        return wrap

    def wait(self, refs: list[_Ref], num_returns: int = 1) -> tuple[list[_Ref], list[_Ref]]:
        last = refs[-1]  # the latest first: results come back out of order
        self.pending.remove(last)
        return [last], refs[:-1]

    def get(self, ref: _Ref) -> Any:
        if ref.error is not None:
            raise ref.error
        return ref.value

    def cancel(self, ref: _Ref, force: bool = False) -> None:
        self.cancelled.append(ref)

    def is_initialized(self) -> bool:
        return True

    def shutdown(self) -> None:
        pass


def test_ray_executor_keeps_order_bounds_flight_and_shares_once() -> None:
    fake = _FakeRay(cpus=2.0)
    ex = RayExecutor(fake, "local", max_in_flight=2)
    shared = {"big": list(range(100))}
    seen: list[int] = []

    def use(item: int, table: dict[str, Any]) -> int:
        return item + len(table["big"])

    out = ex.map(use, list(range(7)), (shared,), on_result=lambda i, r: seen.append(i))
    assert out == [100 + i for i in range(7)]  # in the items' order
    assert sorted(seen) == list(range(7)) and seen != list(range(7))  # as they finished
    assert fake.max_pending <= 2 and fake.submitted == 7
    ex.map(use, [1], (shared,))
    assert len(fake.puts) == 1 and ex.put_count == 1  # the shared object went once
    assert fake.remote_options == {"num_cpus": 1, "max_retries": 3}
    assert ex.workers == 2 and "2 CPUs, 1 per task, at most 2 in flight" in ex.describe()


def test_ray_executor_default_flight_is_twice_the_workers() -> None:
    ex = RayExecutor(_FakeRay(cpus=6.0), "auto", cpus_per_task=2)
    assert ex.workers == 3 and ex.max_in_flight == 6


def test_ray_executor_raises_the_tasks_own_user_error() -> None:
    class RayTaskError(Exception):
        def __init__(self, cause: Exception) -> None:
            super().__init__(str(cause))
            self.cause = cause

    fake = _FakeRay(fail={2: RayTaskError(TorchcapError("frames 40..79 decode to 3 frames"))})
    ex = RayExecutor(fake, "local", max_in_flight=3)
    with pytest.raises(TorchcapError, match="decode to 3 frames"):
        ex.map(_square_plus, list(range(6)), (0,))
    assert fake.cancelled  # the pieces still in flight were cancelled


def test_task_error_names_a_dead_worker_and_other_failures() -> None:
    class WorkerCrashedError(Exception):
        pass

    err = task_error(WorkerCrashedError("gone"), 3, "detect_chunk", 4)
    assert "piece 4 of detect_chunk died 4 time(s)" in str(err)
    assert "rerun the same command" in str(err)
    err = task_error(ValueError("bad\nvalue  here"), 0, "segment_chunk", 1)
    assert str(err) == "piece 1 of segment_chunk failed on Ray (ValueError: bad)"


def test_ray_executor_rejects_bad_settings() -> None:
    with pytest.raises(ConfigError, match="cpus_per_task"):
        RayExecutor(_FakeRay(), "local", cpus_per_task=0)
    with pytest.raises(ConfigError, match="retries"):
        RayExecutor(_FakeRay(), "local", retries=-1)
    with pytest.raises(ConfigError, match="max_in_flight"):
        RayExecutor(_FakeRay(), "local", max_in_flight=0)


def test_run_piece_sets_the_threads() -> None:
    import torch

    before = torch.get_num_threads()

    def threads(item: int) -> int:
        return torch.get_num_threads() + item

    assert run_piece(threads, 1, 0) == 1
    assert torch.get_num_threads() == before


def test_open_executor_without_an_address_is_local(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    assert open_executor(None).name == "local"


def test_open_executor_unreachable_address_is_a_one_line_error() -> None:
    import time
    from importlib.util import find_spec

    from helpers import skip_unless

    skip_unless(find_spec("ray") is not None, "ray is not installed (pip install 'torchcap[dev]')")

    t0 = time.monotonic()
    with pytest.raises(ConfigError, match="cannot reach a Ray cluster at 127.0.0.1:9"):
        open_executor("127.0.0.1:9")
    assert time.monotonic() - t0 < 30
    with pytest.raises(ConfigError, match="expects local, auto or HOST:PORT"):
        open_executor("nonsense")
