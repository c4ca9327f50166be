"""Run a docs page's tested recipe (``<!-- tested: NAME -->`` then a ```python block and a ```sh
block) as it is written, from a folder where ``samples/`` is the repository's."""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def prepare_recipe(doc: str, name: str, tmp_path: Path, monkeypatch) -> list[list[str]]:
    """Run the recipe's Python block in ``tmp_path`` and return its shell commands, one argv per
    line (``\\`` continuations joined), each starting with ``mimika``."""
    tail = (ROOT / "docs" / doc).read_text().split(f"<!-- tested: {name} -->", 1)[1]
    py = tail.split("```python\n", 1)[1].split("```", 1)[0]
    sh = tail.split("```sh\n", 1)[1].split("```", 1)[0].replace("\\\n", " ")
    monkeypatch.chdir(tmp_path)
    (tmp_path / "samples").symlink_to(ROOT / "samples")
    exec(compile(py, doc, "exec"), {})
    commands = [line.split() for line in (ln.strip() for ln in sh.splitlines()) if line]
    assert commands and all(argv[0] == "mimika" for argv in commands)
    return commands
