"""The README and the documentation pages say only what exists: commands, targets, scripts, files and links."""

import ast
import importlib.util
import re
import unicodedata
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = ROOT / "docs"
MAX_README_LINES = 250
# pages written by scripts (their generators own their text); their links are still checked
GENERATED = {
    "results.md",
    "yardstick.md",
    "horizons.md",
    "rl_tuning_ppo.md",
    "rl_ablation.md",
    "sim_to_real.md",
    "rl_offnominal.md",
    "rl_budget.md",
}


def pages():
    return [README, *sorted(DOCS.glob("*.md"))]


def hand_written():
    return [README, *(p for p in sorted(DOCS.glob("*.md")) if p.name not in GENERATED)]


def without_code_blocks(text):
    return re.sub(r"^```.*?^```", "", text, flags=re.M | re.S)


def code_blocks(text, lang=None):
    pattern = rf"^```{lang or r'[a-z]*'}\n(.*?)^```"
    return re.findall(pattern, text, flags=re.M | re.S)


def makefile_targets():
    return set(re.findall(r"^([A-Za-z][\w-]*):", (ROOT / "Makefile").read_text(), flags=re.M))


def slugify(heading):
    """Python-Markdown's toc slug (what MkDocs and, for these headings, GitHub give a heading)."""
    text = re.sub(r"`([^`]*)`", r"\1", heading)
    text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", text)
    text = unicodedata.normalize("NFKD", text).encode("ascii", "ignore").decode("ascii")
    text = re.sub(r"[^\w\s-]", "", text).strip().lower()
    return re.sub(r"[-\s]+", "-", text)


def anchors(path):
    return {slugify(h) for h in re.findall(r"^#{1,6}\s+(.*?)\s*$", without_code_blocks(path.read_text()), flags=re.M)}


def quickstart_commands():
    text = README.read_text()
    block = text.split("## Quickstart", 1)[1].split("```bash", 1)[1].split("```", 1)[0]
    return [line.split("#")[0].strip() for line in block.strip().splitlines()]


def test_readme_is_a_short_guide():
    lines = README.read_text().splitlines()
    assert len(lines) <= MAX_README_LINES, f"README.md has {len(lines)} lines; move reference material to docs/"
    headings = [line for line in lines if line.startswith("## ")]
    for section in ("## Quickstart", "## Using the environments", "## Agents", "## Results", "## Documentation"):
        assert section in headings


def test_readme_quickstart_is_setup_and_the_ci_test_command():
    setup, test = quickstart_commands()
    assert setup == "make setup"
    targets = makefile_targets()
    assert {"setup", "test"} <= targets
    ci = (ROOT / ".ci" / "run").read_text()
    ci_commands = [line.strip() for line in ci.splitlines() if line.strip().startswith("make ")]
    assert ci_commands == [test], f"README's test command {test!r} is not what .ci/run runs: {ci_commands}"


@pytest.mark.parametrize("page", pages(), ids=lambda p: p.name)
def test_every_make_target_mentioned_exists(page):
    mentioned = set(re.findall(r"(?:^|`)make ([a-z][\w-]*)", page.read_text(), flags=re.M))
    missing = mentioned - makefile_targets()
    assert not missing, f"{page.name} mentions make targets the Makefile lacks: {sorted(missing)}"


@pytest.mark.parametrize("page", pages(), ids=lambda p: p.name)
def test_every_script_and_module_mentioned_exists(page):
    text = page.read_text()
    for script in set(re.findall(r"\bscripts/[\w-]+\.py\b", text)):
        assert (ROOT / script).is_file(), f"{page.name} mentions {script}, which does not exist"
    for module in set(re.findall(r"python -m ([\w.]+)", text)):
        if module.split(".")[0] in ("pytest", "pip", "venv", "mkdocs"):
            continue
        assert importlib.util.find_spec(module) is not None, f"{page.name} runs python -m {module}: no such module"


@pytest.mark.parametrize("page", hand_written(), ids=lambda p: p.name)
def test_every_repository_path_mentioned_exists(page):
    tokens = set(re.findall(r"`([\w./*-]+/[\w./*-]*)`", page.read_text()))
    for token in tokens:
        if (
            token.startswith(("runs/", "http", "<"))
            or "/" not in token
            or token.startswith("nmpc_gym/")
            and "-v" in token
        ):
            continue  # run outputs and env ids
        if not re.match(r"^(nmpc_gym|agents|experiments|scripts|studies|tests|docs)/", token):
            continue
        matches = list(ROOT.glob(token)) if "*" in token else [ROOT / token] if (ROOT / token).exists() else []
        assert matches, f"{page.name} mentions {token}, which does not exist"


def reference_module(target):
    """The source file of an API-reference page (the docs build writes one page per module, docs/gen_ref_pages.py)."""
    parts = Path(target).with_suffix("").parts[1:]
    if parts and parts[-1] == "index":
        return ROOT.joinpath(*parts[:-1], "__init__.py")
    return ROOT.joinpath(*parts).with_suffix(".py")


def top_level_names(source):
    """What a module's reference page documents: its own classes, functions and constants, and its __all__."""
    tree = ast.parse(source.read_text())
    names = set()
    for node in tree.body:
        if isinstance(node, (ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            names.add(node.name)
        elif isinstance(node, (ast.Assign, ast.AnnAssign)):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            names.update(t.id for t in targets if isinstance(t, ast.Name))
            if any(isinstance(t, ast.Name) and t.id == "__all__" for t in targets) and node.value is not None:
                names.update(ast.literal_eval(node.value))  # re-exports the page shows
    return names


def check_reference_link(page, label, target):
    """A link into the generated API reference names a module that exists, and a linked `Name` is defined there."""
    source = reference_module(target)
    assert source.is_file(), f"{page.name} links to {target}: no module {source.relative_to(ROOT)}"
    symbol = re.fullmatch(r"`([A-Za-z_]\w*)`", label)
    if symbol:
        assert symbol[1] in top_level_names(source), (
            f"{page.name} links `{symbol[1]}` to {target}, whose module {source.relative_to(ROOT)} does not define it"
        )


@pytest.mark.parametrize("page", pages(), ids=lambda p: p.name)
def test_every_relative_link_resolves(page):
    text = without_code_blocks(page.read_text())
    for label, link in re.findall(r"\[([^\]]*)\]\(([^)\s]+)\)", text):
        if re.match(r"^[a-z]+:", link):
            continue  # https:, mailto:
        target, _, anchor = link.partition("#")
        if page.parent == DOCS and target.startswith("reference/"):
            check_reference_link(page, label, target)
            continue
        path = (page.parent / target).resolve() if target else page
        assert path.exists(), f"{page.name} links to {link}, which does not exist"
        if anchor and path.suffix == ".md":
            assert anchor in anchors(path), f"{page.name} links to {link}: no such heading in {path.name}"


def test_every_hand_written_page_is_in_the_site_nav():
    nav = (ROOT / "mkdocs.yml").read_text()
    for page in hand_written()[1:]:
        assert re.search(rf":\s+{re.escape(page.name)}\s*$", nav, flags=re.M), f"docs/{page.name} is not in mkdocs.yml"
    for name in GENERATED:
        assert re.search(rf":\s+{re.escape(name)}\s*$", nav, flags=re.M), f"docs/{name} is not in mkdocs.yml"


def test_readme_environment_snippet_runs():
    (snippet,) = [b for b in code_blocks(README.read_text(), "python") if "import nmpc_gym  # registers" in b]
    namespace = {}
    exec(compile(snippet, "README.md", "exec"), namespace)  # the README's own example
    assert namespace["x"].shape == (4,) and namespace["r_preview"].shape[1] == 2
    namespace["env"].close()


def test_readme_lab_workflow_snippet_runs():
    """The five lines of the lab workflow, verbatim: identify the rig, make the agent with the identified model, run
    it (about 20 s: the 30 s experiment and one episode)."""
    import numpy as np

    (snippet,) = [b for b in code_blocks(README.read_text(), "python") if "identify(" in b]
    namespace: dict = {}
    exec(compile(snippet, "README.md", "exec"), namespace)
    assert namespace["agent"].observer is not None and namespace["agent"].dead_zone is not None
    assert np.isfinite(namespace["episode"].actions).all() and not namespace["episode"].terminated


def test_the_own_plant_page_example_is_the_example_plant(tmp_path, monkeypatch):
    """docs/own_plant.md's code, run as a module of its own, defines the plant of tests/example_plant.py."""
    import dataclasses
    import importlib

    import numpy as np

    monkeypatch.syspath_prepend(str(ROOT / "tests"))
    from example_plant import SPRING, SpringParams, spring_deriv

    code = code_blocks((DOCS / "own_plant.md").read_text(), "python")[0]
    (tmp_path / "page_spring.py").write_text(code)
    monkeypatch.syspath_prepend(str(tmp_path))
    module = importlib.import_module("page_spring")
    for f in dataclasses.fields(SPRING):
        if f.name not in ("params_type", "deriv", "draw", "canvas_extent"):
            assert getattr(module.SPRING, f.name) == getattr(SPRING, f.name), f.name
    assert [(f.name, f.default) for f in dataclasses.fields(module.SPRING.params_type)] == [
        (f.name, f.default) for f in dataclasses.fields(SpringParams)
    ]
    rng = np.random.default_rng(0)
    p = SpringParams().to_array()
    for _ in range(20):
        x, u = rng.normal(size=2), rng.normal(size=1)
        a, b = np.empty(2), np.empty(2)
        module.spring_deriv(x, u, p, a)
        spring_deriv(x, u, p, b)
        np.testing.assert_array_equal(a, b)


def test_the_readme_agents_table_lists_every_agent():
    import agents

    section = README.read_text().split("## Agents", 1)[1].split("\n## ", 1)[0]
    rows = [line for line in section.splitlines() if line.startswith("| `")]
    listed = {name for row in rows for name in re.findall(r"`(\w+)`", row.split("|")[1])}
    assert listed == set(agents.AGENT_NAMES)


NUMBER = re.compile(r"-?\d+(?:\.\d+)?(?:e-?\d+)?")


def flat(value):
    """The numbers of a field value or range, flattened: 0.1, (0.1, 1.0), ((0.5, 6.0), (0.3, 3.0))."""
    if isinstance(value, (tuple, list)):
        return [x for v in value for x in flat(v)]
    return [float(value)]


def page_numbers(cell):
    """The numbers of a table cell, joint by joint: "0.5 – 6.0 / 0.3 – 3.0 (log)" -> [0.5, 6.0, 0.3, 3.0]."""
    return [float(x) for x in NUMBER.findall(cell.replace("(log)", ""))]


def rig_table(heading):
    """{field: (lab cell, range cell)} of the table under ``heading`` in docs/rig_sources.md."""
    section = (DOCS / "rig_sources.md").read_text().split(heading + "\n", 1)[1].split("\n## ", 1)[0]
    rows = [line.split("|")[1:-1] for line in section.splitlines() if line.startswith("| `")]
    return {cells[0].strip().strip("`"): (cells[2], cells[3]) for cells in rows}


@pytest.mark.parametrize("plant, heading", [("arm", "## The two-link arm"), ("pendulum", "## The pendulum")])
def test_the_rig_sources_page_has_the_code_s_ranges(plant, heading):
    """docs/rig_sources.md is written by hand: each plant's table lists exactly the fields its rig family draws,
    with the family's lab value and range (the numbers, joint by joint) and whether it is drawn log-uniformly."""
    from nmpc_gym.plants.arm import ARM
    from nmpc_gym.plants.pendulum import PENDULUM

    rig = {"arm": ARM, "pendulum": PENDULUM}[plant].rig
    table = rig_table(heading)
    assert set(table) == set(rig.ranges), sorted(set(table) ^ set(rig.ranges))
    for name, (lab, drawn) in table.items():
        assert page_numbers(lab) == pytest.approx(flat(getattr(rig.lab, name))), (plant, name, lab)
        assert page_numbers(drawn) == pytest.approx(flat(rig.ranges[name])), (plant, name, drawn)
        assert ("(log)" in drawn) == (name in rig.log), (plant, name, drawn)
    # the negative control: a range off by a digit is told apart
    assert page_numbers("0.88 – 1.13") != pytest.approx(flat(rig.ranges["torque_gain"]))


# -- the README's Layout block against the tree ----------------------------------------------------------------
PACKAGES = ("nmpc_gym", "agents", "experiments")


def layout_entries(text):
    """{path: description} of a Layout block: a line at column 0 opens an entry (its path, then the
    description); indented lines continue it."""
    entries: dict[str, str] = {}
    last = None
    for line in text.splitlines():
        if line and not line[0].isspace():
            path, _, description = line.partition(" ")
            last = path.rstrip("/")
            entries[last] = description.strip()
        elif line.strip():
            entries[last] += " " + line.strip()
    return entries


def named_modules(entry, description):
    """The modules a description names (``name.py``; a name with a slash is relative to the checkout)."""
    return {Path(m) if "/" in m else Path(entry) / m for m in re.findall(r"([\w/]+\.py)\b", description)}


def package_modules(root):
    """Every module of the packages (``__init__`` and ``__main__`` aside)."""
    return {
        p.relative_to(root)
        for package in PACKAGES
        for p in (root / package).rglob("*.py")
        if "__pycache__" not in p.parts and p.name not in ("__init__.py", "__main__.py")
    }


def layout_problems(entries, root):
    """(listed paths that do not exist, package modules the block does not name)."""
    listed = {Path(e) for e in entries} | {m for e, d in entries.items() for m in named_modules(e, d)}
    missing = sorted(str(p) for p in listed if not (root / p).exists())
    unlisted = sorted(str(m) for m in package_modules(root) if m not in listed)
    return missing, unlisted


def test_the_readme_layout_lists_every_module_and_nothing_else():
    block = code_blocks(README.read_text().split("## Layout", 1)[1])[0]
    missing, unlisted = layout_problems(layout_entries(block), ROOT)
    assert not missing, f"the README's Layout block lists what does not exist: {missing}"
    assert not unlisted, f"the README's Layout block does not name these modules: {unlisted}"


def test_the_layout_check_finds_a_missing_and_an_unlisted_module(tmp_path):
    for path in ("nmpc_gym/__init__.py", "nmpc_gym/task.py", "nmpc_gym/extra.py", "agents/pid.py"):
        (tmp_path / path).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / path).write_text("")
    (tmp_path / "experiments").mkdir()
    block = "nmpc_gym/    task.py (the task), gone.py\nagents/      controllers:\n             pid.py\n"
    assert layout_entries(block) == {"nmpc_gym": "task.py (the task), gone.py", "agents": "controllers: pid.py"}
    assert layout_problems(layout_entries(block), tmp_path) == (["nmpc_gym/gone.py"], ["nmpc_gym/extra.py"])


# -- what make demo runs, as the README and docs/evaluation.md say it ------------------------------------------
def demo_arguments():
    """The parsed arguments of ``make demo``'s ``scripts/evaluate.py`` command (the Makefile's recipe)."""
    import shlex

    from experiments.cli import evaluate_parser

    recipe = (ROOT / "Makefile").read_text().split("\ndemo:", 1)[1].split("\n\n", 1)[0]
    (command,) = [line.strip() for line in recipe.splitlines()[1:] if "scripts/evaluate.py" in line]
    words = shlex.split(command)
    return evaluate_parser().parse_args(words[words.index("scripts/evaluate.py") + 1 :])


def test_the_demo_runs_the_default_agents_the_readme_and_the_evaluation_page_name():
    from experiments.cli import DEFAULT_AGENTS, DEFAULT_REFERENCES

    args = demo_arguments()
    assert args.agents == list(DEFAULT_AGENTS) and args.references == list(DEFAULT_REFERENCES)
    sentence = README.read_text().split("`make demo` runs", 1)[1].split("prints", 1)[0]
    assert re.findall(r"`(\w+)`", sentence) == list(DEFAULT_AGENTS), sentence
    page = (DOCS / "evaluation.md").read_text().split("(`make demo`)", 1)[1].split("seeds", 1)[0]
    sets = re.findall(r"\{([^}]*)\}", page)
    assert [a.strip() for a in sets[0].split(",")] == list(DEFAULT_AGENTS), page
    assert [r.strip() for r in sets[1].split(",")] == list(DEFAULT_REFERENCES), page
