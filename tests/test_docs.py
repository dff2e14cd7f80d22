"""Every ``python`` code block in ``docs/*.md`` runs.

The convention (also stated in ``docs/index.md``):

* A page's blocks run in order in one namespace, as a reader would paste them into one session,
  in a fresh temporary working directory, with ``__name__ == "__main__"``.
* Blocks show real budgets (the paper's steps and episodes). Here they run with small ones: every
  budget argument named in :data:`BUDGETS` is capped, wherever the block passes it (or leaves it at
  its default, or puts it in a ``cfg`` dict), in the training and evaluation entry points of
  :data:`CAPPED`. Nothing else changes.
* A block preceded by ``<!-- docs-test: skip REASON -->`` is not run (for instance one that needs
  a Ray cluster); one preceded by ``<!-- docs-test: slow REASON -->`` runs only in the slow run
  (``pytest -m slow``), and later blocks must not depend on it. REASON is required.
"""

from __future__ import annotations

import functools
import importlib
import inspect
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

DOCS = Path(__file__).resolve().parent.parent / "docs"

# Budget arguments and their caps in the test run.
BUDGETS = {
    "total_timesteps": 300,
    "steps_per_iteration": 100,
    "max_iterations": 1,
    "n_rollouts": 4,
    "n_workers": 1,
    "n_episodes": 4,
    "n_simulations": 16,
    "n_steps": 20_000,
    "eval_freq": 150,
    "timesteps": 300,  # skrl's trainer cfg
}

# (module, attribute path) of each capped entry point: SB3's off-policy learn (SAC, ROSAC),
# AROSAC's constructor and learn, MADDPG's and PAIRED's learn, evaluate and its callback, the MCTS
# adversary, Q-learning and the reproduce sweep.
CAPPED = [
    ("stable_baselines3.common.off_policy_algorithm", "OffPolicyAlgorithm.learn"),
    ("robust_options.algos.baselines.maddpg", "MADDPG.learn"),
    ("robust_options.algos.baselines.paired", "PAIRED.learn"),
    ("robust_options.algos.arosac", "AROSAC.__init__"),
    ("robust_options.algos.arosac", "AROSAC.learn"),
    ("robust_options.eval.callbacks", "RobustEvalCallback.__init__"),
    ("robust_options.eval.adversaries", "MCTSAdversary.__init__"),
    ("robust_options.eval", "evaluate"),
    ("robust_options.eval.callbacks", "evaluate"),
    ("robust_options.algos.tabular", "robust_q_learning"),
    ("skrl.trainers.torch", "SequentialTrainer.__init__"),
]

_FENCE = re.compile(
    r"(?P<marker><!-- docs-test: (?P<kind>skip|slow)(?P<reason>[^>]*?)-->\s*\n)?```python\n(?P<code>.*?)```", re.S
)


def _blocks(page: Path) -> list[tuple[int, str, str | None]]:
    """``(line, code, marker)`` of each python block of ``page``; marker ``"skip"``, ``"slow"`` or ``None``."""
    text = page.read_text()
    blocks = []
    for match in _FENCE.finditer(text):
        line = text.count("\n", 0, match.start("code")) + 1
        if match.group("marker") is not None and not match.group("reason").strip():
            raise AssertionError(f"{page.name}:{line}: a docs-test {match.group('kind')} marker needs a reason")
        blocks.append((line, match.group("code"), match.group("kind")))
    return blocks


def _cap(name: str, value):
    cap = BUDGETS[name]
    return cap if value is None or (isinstance(value, int) and value > cap) else value


def _capped(function):
    """``function`` with every budget argument of :data:`BUDGETS` it takes (or finds in a ``cfg`` dict) capped."""
    signature = inspect.signature(function)
    names = [name for name in BUDGETS if name in signature.parameters]

    @functools.wraps(function)
    def wrapper(*args, **kwargs):
        bound = signature.bind(*args, **kwargs)
        bound.apply_defaults()
        for name in names:
            bound.arguments[name] = _cap(name, bound.arguments.get(name))
        cfg = bound.arguments.get("cfg")
        if isinstance(cfg, dict):
            # skrl's trainer closes its env from an atexit hook that logs, after pytest has closed the
            # captured streams ("--- Logging error ---" at the end of the run): the test closes nothing.
            bound.arguments["cfg"] = {
                "close_environment_at_exit": False,
                **{key: _cap(key, v) if key in BUDGETS else v for key, v in cfg.items()},
            }
        return function(*bound.args, **bound.kwargs)

    return wrapper


@pytest.fixture
def small_budgets(monkeypatch):
    for module_name, path in CAPPED:
        try:
            owner = importlib.import_module(module_name)
        except ImportError:  # an optional client that is not installed: a page using it fails anyway
            continue
        *parents, name = path.split(".")
        for parent in parents:
            owner = getattr(owner, parent)
        monkeypatch.setattr(owner, name, _capped(getattr(owner, name)))


@pytest.fixture
def isolated_env_registry():
    """Envs and algorithms a page registers (contract.md's Corridor, cli.md's example) are gone afterwards:
    later tests see the built-in tables."""
    import gymnasium as gym

    from robust_options.algos.registry import ALGORITHMS
    from robust_options.envs import registry

    saved = [
        (gym.registry, dict(gym.registry)),
        (registry._REGISTRY, dict(registry._REGISTRY)),
        (ALGORITHMS, dict(ALGORITHMS)),
    ]
    yield
    for table, entries in saved:
        table.clear()
        table.update(entries)


PAGES = sorted(page for page in DOCS.glob("*.md") if _blocks(page))
SLOW_PAGES = [page for page in PAGES if any(marker == "slow" for _, _, marker in _blocks(page))]


# Pages whose blocks need an optional extra, and the modules it brings: skipped without them.
EXTRA_PAGES = {"ant_rooms.md": ("mujoco",), "pick_place.md": ("mujoco", "gymnasium_robotics")}


def _run_page(page: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, *, slow: bool) -> None:
    for module in EXTRA_PAGES.get(page.name, ()):
        pytest.importorskip(module, reason=f"{page.name} needs the mujoco extra (pip install robust-options[mujoco])")
    monkeypatch.chdir(tmp_path)
    import matplotlib

    matplotlib.use("Agg")  # no display
    namespace = {"__name__": "__main__"}
    for line, code, marker in _blocks(page):
        if marker == "skip" or (marker == "slow" and not slow):
            continue
        try:
            exec(compile(code, f"{page.name}:{line}", "exec"), namespace)
        except Exception as error:
            raise AssertionError(
                f"{page.name}, the block at line {line} fails: {type(error).__name__}: {error}"
            ) from error


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
@pytest.mark.filterwarnings("ignore::UserWarning")
@pytest.mark.parametrize("page", PAGES, ids=[page.name for page in PAGES])
def test_every_python_block_of_the_page_runs(page, small_budgets, isolated_env_registry, tmp_path, monkeypatch):
    _run_page(page, tmp_path, monkeypatch, slow=False)


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore::DeprecationWarning")
@pytest.mark.filterwarnings("ignore::UserWarning")
@pytest.mark.parametrize("page", SLOW_PAGES, ids=[page.name for page in SLOW_PAGES])
def test_every_python_block_of_the_page_runs_slow_ones_included(
    page, small_budgets, isolated_env_registry, tmp_path, monkeypatch
):
    _run_page(page, tmp_path, monkeypatch, slow=True)


def test_skip_markers_need_a_reason(tmp_path):
    page = tmp_path / "page.md"
    page.write_text("<!-- docs-test: skip -->\n```python\nraise SystemExit\n```\n")
    with pytest.raises(AssertionError, match="skip marker needs a reason"):
        _blocks(page)
    page.write_text(
        "<!-- docs-test: skip needs a cluster -->\n```python\nx = 1\n```\n"
        "<!-- docs-test: slow trains -->\n```python\nz = 3\n```\n```python\ny = 2\n```\n"
    )
    assert [(marker, code) for _, code, marker in _blocks(page)] == [
        ("skip", "x = 1\n"),
        ("slow", "z = 3\n"),
        (None, "y = 2\n"),
    ]


def test_budgets_are_capped_but_smaller_values_kept():
    def train(total_timesteps, n_episodes=100, other=10**9):
        return total_timesteps, n_episodes, other

    capped = _capped(train)
    assert capped(10**6) == (300, 4, 10**9)
    assert capped(50, n_episodes=2) == (50, 2, 10**9)
    trainer = _capped(lambda env, cfg=None: cfg)
    capped_cfg = trainer(None, cfg={"timesteps": 10**6, "headless": True})
    assert capped_cfg == {"timesteps": 300, "headless": True, "close_environment_at_exit": False}


def test_the_site_builds_strictly(tmp_path):
    """``mkdocs build --strict``: no broken link, no docstring the API reference cannot parse."""
    pytest.importorskip("mkdocs")
    pytest.importorskip("mkdocstrings_handlers.python")
    root = DOCS.parent
    completed = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")],
        cwd=root,
        capture_output=True,
        text=True,
        env={**os.environ, "NO_MKDOCS_2_WARNING": "1"},
        timeout=300,
    )
    assert completed.returncode == 0, completed.stderr[-3000:]
    api = (tmp_path / "site" / "api" / "index.html").read_text(encoding="utf-8")
    # The docstrings' Sphinx roles became links (docs/_ext/sphinx_roles.py), none is printed as written.
    assert not re.search(r":(class|func|meth|attr|mod|data|exc|obj):", api)
    link = r'<a class="autorefs autorefs-internal"[^>]*href="#robust_options\.algos\.rosac\.rosac\.PolicySnapshot"'
    assert re.search(link, api)
    assert len(re.findall(r'class="autorefs autorefs-internal"', api)) > 200
    assert "_init_setup_model" not in api  # SB3's private constructor argument is no part of the API
    assert not (tmp_path / "site" / "_ext").exists()


def test_sphinx_roles_resolve_from_the_docstring_s_scope_through_imports():
    griffe = pytest.importorskip("griffe")
    sys.path.insert(0, str(DOCS / "_ext"))
    try:
        roles = importlib.import_module("sphinx_roles")
    finally:
        sys.path.pop(0)
    package = griffe.load("robust_options", search_paths=[str(DOCS.parent / "src")])
    rosac = package["algos.rosac.rosac.ROSAC"]
    # a class named from a method of another class in the same module
    assert roles.resolve(package, rosac["exploration_adversary"], "EpsilonGreedyAdversary") == (
        "robust_options.algos.rosac.rosac.EpsilonGreedyAdversary"
    )
    # an imported name, followed to where it is defined
    assert roles.resolve(package, rosac, "MultiTaskPolicy") == "robust_options.algos.rosac.policies.MultiTaskPolicy"
    assert roles.resolve(package, rosac, "torch.Generator") == "torch.Generator"  # outside: kept, shown as code
    text = roles.rewrite(
        "see :class:`~robust_options.algos.rosac.rosac.PolicySnapshot` and :meth:`learn`", package, rosac
    )
    assert text == (
        'see <autoref identifier="robust_options.algos.rosac.rosac.PolicySnapshot" optional><code>PolicySnapshot'
        '</code></autoref> and <autoref identifier="robust_options.algos.rosac.rosac.ROSAC.learn" optional><code>'
        "learn</code></autoref>"
    )
