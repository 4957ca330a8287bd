import os

import pytest

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")


@pytest.fixture(autouse=True)
def _code_as_at_its_first_use(monkeypatch):
    """The code fingerprint a test's run directories are created and resumed with: the checkout's when the test first
    asks for it, so that files other people edit in a shared checkout while a test runs do not make its own resume
    refuse (the fingerprint's own tests replace it; the processes a test starts take theirs)."""
    from nmpc_gym.evaluation import provenance

    taken: list[dict] = []
    fresh = provenance.current_code

    def frozen() -> dict:
        if not taken:
            taken.append(fresh())
        return taken[0]

    monkeypatch.setattr(provenance, "current_code", frozen)
