import pytest


@pytest.fixture(autouse=True)
def _private_known_cells(tmp_path_factory, monkeypatch):
    """Clients pin cell keys in a known-cells file: never the developer's own (~/.config)."""
    monkeypatch.setenv("CELLCTL_KNOWN_CELLS", str(tmp_path_factory.mktemp("known") / "known_cells.json"))
