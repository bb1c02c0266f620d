"""Fixtures shared by every test folder: the external data sets, skipping with the reason when absent."""

from __future__ import annotations

import pytest

from epcontrol import data


def _data_dir(dataset: str):
    """The folder of ``dataset`` (holding its marker), else skip the test saying where it is looked for."""
    ds, d = data.DATASETS[dataset], data.find_data_dir(dataset)
    if d is None or not (d / ds.marker).exists():
        pytest.skip(f"the {dataset} data (../shared/data/{ds.folder} or ${ds.env_var}) is not available")
    return d


@pytest.fixture(scope="session")
def tongue_dir():
    """The tongue data package's folder (the test is skipped without it)."""
    return _data_dir("tongue")


@pytest.fixture(scope="session")
def badin_dir():
    """The Badin face data's folder (the test is skipped without it)."""
    return _data_dir("badinface")


@pytest.fixture
def copy_data(tmp_path):
    """``copy_data(folder)``: a writable copy of a (read-only) data folder in the test's temporary
    folder, under the same name."""
    import shutil

    def copy(src):
        d = tmp_path / src.name
        shutil.copytree(src, d)
        for p in d.rglob("*"):
            p.chmod(0o755 if p.is_dir() else 0o644)
        return d

    return copy
