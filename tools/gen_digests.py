"""Record tests/data/digests.json: the bit-identity digests of tests/digests.py's runs with this
install's versions (`make digests`). Run it on the commit *before* a change whose results must
stay bit-identical, then make the change and run the tests."""

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from digests import FILE, RUNS, digest, every, installed, scenario  # noqa: E402

import jaxsmc as js  # noqa: E402


def main() -> None:
    out = {}
    for key in RUNS:
        out[key] = digest(js.simulate(scenario(key), log_every=1))
        print(f"{key}: {out[key]}", flush=True)
    for x64 in (False, True):
        every_ = every(x64)
        print(f"{len(every_)} scenario digests ({'float64' if x64 else 'float32'})", flush=True)
        out |= every_
    doc = {"versions": installed(), "digests": out}
    tmp = FILE.with_suffix(".tmp")
    tmp.write_text(json.dumps(doc, indent=2) + "\n")
    tmp.replace(FILE)
    print(f"wrote {FILE.relative_to(Path.cwd()) if FILE.is_relative_to(Path.cwd()) else FILE}")


if __name__ == "__main__":
    main()
