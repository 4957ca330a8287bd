"""Generate the API reference pages (mkdocs-gen-files): one page per public module of the packages.

Walks the package directories, so a module that moves or appears gets its page without editing this list;
private modules (``_name``) and ``__main__`` are skipped. The env classes show their runtime docstrings (with
the tables ``nmpc_gym.envs.docs.document_env`` appends) through the griffe extension in
``docs/gen_griffe_runtime_docstrings.py``.
"""

from pathlib import Path

import mkdocs_gen_files

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("nmpc_gym", "agents", "experiments")  # those that exist when the site is built

nav = mkdocs_gen_files.Nav()
for package in PACKAGES:
    if not (ROOT / package / "__init__.py").is_file():
        continue
    for path in sorted((ROOT / package).rglob("*.py")):
        parts = path.relative_to(ROOT).with_suffix("").parts
        if any(part.startswith("_") and part != "__init__" for part in parts) or parts[-1] == "__main__":
            continue
        doc_parts = parts
        if parts[-1] == "__init__":
            parts, doc_parts = parts[:-1], (*parts[:-1], "index")
        if any(not (ROOT.joinpath(*parts[:i]) / "__init__.py").is_file() for i in range(1, len(parts))):
            continue  # not inside a package chain (e.g. a stray script folder)
        identifier = ".".join(parts)
        doc_path = Path("reference", *doc_parts).with_suffix(".md")
        nav[parts] = doc_path.relative_to("reference").as_posix()
        with mkdocs_gen_files.open(doc_path, "w") as page:
            page.write(f"# `{identifier}`\n\n::: {identifier}\n")
        mkdocs_gen_files.set_edit_path(doc_path, path.relative_to(ROOT))

with mkdocs_gen_files.open("reference/SUMMARY.md", "w") as summary:
    summary.writelines(nav.build_literate_nav())
