"""``python -m bench``: list the benchmarks; ``python -m bench.<name> --help`` for each."""
import pkgutil
from pathlib import Path

for mod in pkgutil.iter_modules([str(Path(__file__).parent)]):
    if not mod.name.startswith("_"):
        print(f"python -m bench.{mod.name}")
