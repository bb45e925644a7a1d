"""One error root: every exception class icocal defines derives from IcocalError, and the
tree in icocal.errors names it, so that tree stays the one place to read them all."""

from __future__ import annotations

import importlib
import inspect
import pkgutil

import pytest

import icocal
from icocal.errors import IcocalError
from icocal.segmentation import FaceSegmenter, SegmentationError, SegmenterConfig, SegmenterMode
from icocal.store import NotFoundError, UnknownDeviceError

# Importing these runs them: `python -m icocal`, and Alembic's env.py (which refuses to run
# outside icocal.store.migrate).
NOT_IMPORTABLE = {"icocal.__main__", "icocal.store.migrations.env"}


def _exception_classes() -> dict[str, type[BaseException]]:
    found: dict[str, type[BaseException]] = {}
    for info in pkgutil.walk_packages(icocal.__path__, "icocal."):
        if info.name in NOT_IMPORTABLE or ".migrations.versions." in info.name:
            continue
        module = importlib.import_module(info.name)
        for name, value in vars(module).items():
            if (
                inspect.isclass(value)
                and issubclass(value, BaseException)
                and value.__module__ == module.__name__
            ):
                found[f"{module.__name__}.{name}"] = value
    return found


EXCEPTIONS = _exception_classes()


def test_the_walk_finds_the_packages_errors() -> None:
    names = {cls.__name__ for cls in EXCEPTIONS.values()}
    for expected in (
        "HardwareError",
        "CalibrationError",
        "RegistryError",
        "DaemonError",
        "CliError",
    ):
        assert expected in names


@pytest.mark.parametrize("qualified", sorted(EXCEPTIONS))
def test_every_exception_derives_from_the_root_and_is_in_the_tree(qualified: str) -> None:
    cls = EXCEPTIONS[qualified]
    assert issubclass(cls, IcocalError), f"{qualified} does not derive from IcocalError"
    assert cls.__name__.endswith("Error")
    tree = icocal.errors.__doc__ or ""
    assert cls.__name__ in tree, f"{qualified} is missing from the tree in icocal.errors"


def test_value_errors_stay_value_errors() -> None:
    triggered = FaceSegmenter(SegmenterConfig(mode=SegmenterMode.TRIGGERED))
    with pytest.raises(ValueError, match=r"face number must be an integer 1\.\.20") as caught:
        triggered.declare_face(21)
    assert isinstance(caught.value, SegmentationError)
    assert issubclass(UnknownDeviceError, NotFoundError) and issubclass(NotFoundError, LookupError)
