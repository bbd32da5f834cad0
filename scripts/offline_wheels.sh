#!/usr/bin/env bash
# Download, on a machine with network, every wheel `sms` needs beyond an existing CUDA PyTorch, for a
# machine without network (a GPU node): install them there with `scripts/setup.sh --offline DIR`.
#   scripts/offline_wheels.sh --python 3.12 --out DIR [--part-mb 60] [--extras warp,test]
# The pins are pyproject.toml's ([project].dependencies and the chosen extras; default: warp), the wheels
# CPython X.Y ones for manylinux x86_64 (glibc up to 2.28, as CUDA torch's own wheels need). torch, and
# with it its nvidia-* and triton wheels (several GB), is left out: the resolver is given a stand-in
# torch wheel without dependencies, which is then removed. DIR gets the wheels, the `sms` wheel built
# from this checkout, requirements.txt (what was downloaded) and MANIFEST.sha256; with --part-mb N every
# file over N MiB is split into NAME.part000, NAME.part001, ... (warp-lang's wheel alone is ~150 MB).
set -euo pipefail
ROOT=$(cd "$(dirname "$0")/.." && pwd)
PY=$ROOT/.venv/bin/python
source "$ROOT/scripts/wheel_parts.sh"

usage="usage: scripts/offline_wheels.sh --python 3.12 --out DIR [--part-mb 60] [--extras warp,test]"
die() { echo "error: $*" >&2; exit 2; }

target="" out="" part_mb=0 extras=warp
while [ $# -gt 0 ]; do
  # --opt=value is --opt value
  if [[ $1 == --*=* ]]; then set -- "${1%%=*}" "${1#*=}" "${@:2}"; fi
  case "$1" in
    --python | --out | --part-mb | --extras)
      [ $# -ge 2 ] && [[ $2 != --* ]] || die "$1 needs a value; $usage"
      case "$1" in
        --python) target=$2 ;;
        --out) out=$2 ;;
        --part-mb) part_mb=$2 ;;
        --extras) extras=$2 ;;
      esac
      shift 2 ;;
    -h | --help) echo "$usage"; exit 0 ;;
    *) die "unknown option '$1'; the options: --python X.Y, --out DIR, --part-mb N, --extras A,B; $usage" ;;
  esac
done
[ -n "$target" ] || die "--python is missing (the target's Python version, e.g. --python 3.12); $usage"
[[ $target =~ ^3\.[0-9]{1,2}$ ]] || die "--python '$target' is not a Python version like 3.12 (the choices: 3.11, 3.12, 3.13, ...)"
[ -n "$out" ] || die "--out is missing (the folder to make); $usage"
[[ $part_mb =~ ^[0-9]+$ ]] || die "--part-mb '$part_mb' is not a whole number of MiB (e.g. --part-mb 60; 0: no splitting)"
[ "$extras" = none ] && extras=""
[ ! -e "$out" ] || die "--out $out exists already: remove it or name a new folder"
[ -x "$PY" ] || die "$PY not found: run scripts/setup.sh first (this script uses the project's pip)"

# meta CMD ARGS: the steps that need Python (packaging, tomllib, zipfile)
meta() {
  "$PY" - "$@" <<'EOF'
import email, sys, tomllib, zipfile
from pathlib import Path
from packaging.markers import default_environment
from packaging.requirements import Requirement
from packaging.specifiers import SpecifierSet
from packaging.utils import canonicalize_name, parse_wheel_filename

TORCH = {"torch", "triton"}  # and nvidia-*: the node's own torch brings them

def torch_side(name):
    return canonicalize_name(name) in TORCH or canonicalize_name(name).startswith("nvidia-")

def pins(pyproject, extras=(), target=None):
    """pyproject's requirements for these extras, torch's pin apart; refuses bad extras / Python."""
    project = tomllib.loads(Path(pyproject).read_text())["project"]
    optional = project.get("optional-dependencies", {})
    for extra in extras:
        if extra not in optional:
            sys.exit(f"error: --extras: no extra '{extra}' in pyproject.toml; the choices: "
                     f"{', '.join(optional)} (comma-separated, or none)")
    if target and target not in SpecifierSet(project.get("requires-python", "")):
        sys.exit(f"error: --python {target}: sms requires Python {project['requires-python']}")
    reqs = [Requirement(r) for r in project["dependencies"] + [r for e in extras for r in optional[e]]]
    return [r for r in reqs if not torch_side(r.name)], [r for r in reqs if canonicalize_name(r.name) == "torch"]

def wheels(folder):
    return {canonicalize_name(parse_wheel_filename(p.name)[0]): p for p in Path(folder).glob("*.whl")}

def requires(wheel):
    with zipfile.ZipFile(wheel) as z:
        name = next(n for n in z.namelist() if n.count("/") == 1 and n.endswith(".dist-info/METADATA"))
        return email.message_from_bytes(z.read(name)).get_all("Requires-Dist") or []

cmd, args = sys.argv[1], sys.argv[2:]
if cmd == "reqs":  # reqs PYPROJECT EXTRAS TARGET: one requirement a line
    reqs, _ = pins(args[0], [e for e in args[1].split(",") if e], args[2])
    print("\n".join(map(str, reqs)))
elif cmd == "stub":  # stub PYPROJECT DIR: a torch wheel of torch's pinned version, without dependencies
    _, torch = pins(args[0])
    spec = str(torch[0].specifier) if torch else ""
    if not spec.startswith("=="):
        sys.exit(f"error: pyproject.toml pins torch as '{spec}'; this script needs an exact pin (torch==X.Y.Z)")
    version = spec[2:]
    info = f"torch-{version}.dist-info"
    path = Path(args[1]) / f"torch-{version}-py3-none-any.whl"
    with zipfile.ZipFile(path, "w") as z:
        z.writestr(f"{info}/METADATA", f"Metadata-Version: 2.1\nName: torch\nVersion: {version}\n")
        z.writestr(f"{info}/WHEEL", "Wheel-Version: 1.0\nGenerator: offline_wheels.sh\nRoot-Is-Purelib: true\n"
                                    "Tag: py3-none-any\n")
        z.writestr(f"{info}/RECORD", "")
    print(path)
elif cmd == "missing":  # missing PYPROJECT EXTRAS TARGET DIR: requirements of the target nobody downloaded
    # pip evaluates markers (python_version < "3.12", ...) for the Python it runs on, not for --python-version:
    # walk the downloaded wheels' metadata with the target's markers instead
    target = args[2]
    env = default_environment() | {"python_version": target, "python_full_version": target + ".0",
                                   "implementation_name": "cpython", "platform_python_implementation": "CPython",
                                   "sys_platform": "linux", "platform_system": "Linux", "os_name": "posix",
                                   "platform_machine": "x86_64"}
    have, done, missing = wheels(args[3]), {}, set()
    todo = [(canonicalize_name(r.name), set(r.extras)) for r in pins(args[0], [e for e in args[1].split(",") if e], target)[0]]
    while todo:
        name, extras = todo.pop()
        if torch_side(name):
            continue
        if name not in have:
            missing.add(name)
            continue
        new = ({""} if name not in done else set()) | (extras - done.get(name, set()))
        if not new:
            continue
        done[name] = done.get(name, set()) | new
        for line in requires(have[name]):
            req = Requirement(line)
            if req.marker is None or any(req.marker.evaluate(env | {"extra": e}) for e in new):
                todo.append((canonicalize_name(req.name), set(req.extras)))
    print("\n".join(sorted(missing)))
elif cmd == "requirements":  # requirements DIR: name==version of each downloaded wheel
    for name, path in sorted(wheels(args[0]).items()):
        if name != "sms":
            print(f"{name}=={parse_wheel_filename(path.name)[1]}")
EOF
}

# bad extras or a Python that sms does not support are refused before anything is written
reqs=$(meta reqs "$ROOT/pyproject.toml" "$extras" "$target" 2>&1) || die "$(tail -n1 <<<"${reqs#error: }")"
parent=$(dirname "$out")
mkdir -p "$parent"
# everything happens in a folder next to DIR, renamed to DIR at the end
work=$(cd "$(mktemp -d "$parent/.$(basename "$out").XXXXXX")" && pwd)
trap 'rm -rf "$work"' EXIT
mkdir "$work/out" "$work/stub" "$work/src" "$work/built"
stub=$(meta stub "$ROOT/pyproject.toml" "$work/stub") || exit 2

# glibc 2.28 down to 2.17 (manylinux2014 adds manylinux2010 and manylinux1)
platforms=(--platform manylinux2014_x86_64)
for minor in $(seq 28 -1 17); do platforms+=(--platform "manylinux_2_${minor}_x86_64"); done
download() {
  "$PY" -m pip download -q --disable-pip-version-check --only-binary=:all: --implementation cp \
    --python-version "$target" "${platforms[@]}" --find-links "$work/built" -d "$work/out" "torch @ file://$stub" "$@"
}
# download_or_build REQ...: download; a requirement with no wheel on the index (only a source archive) is
# built here into a wheel, kept if pure Python (py3-none-any), and the download tried again
download_or_build() {
  local tries=0 req
  until download "$@" 2>"$work/pip.err"; do
    req=$(sed -n 's/^ERROR: No matching distribution found for \(.*\)$/\1/p' "$work/pip.err" | sed 's/ (from .*)$//' | head -n1)
    if [ -z "$req" ] || [ $((tries += 1)) -gt 10 ] || ! "$PY" -m pip wheel -q --disable-pip-version-check --no-deps \
         --no-binary :all: "$req" -w "$work/built" >>"$work/pip.err" 2>&1; then
      cat "$work/pip.err" >&2
      echo "error: pip could not download ${req:-the wheels} (above)" >&2; exit 1
    fi
    if ls "$work/built" | grep -v -e '-py3-none-any\.whl$' -e '-py2\.py3-none-any\.whl$' | grep -q .; then
      echo "error: $req has no wheel for CPython $target on manylinux x86_64 and its source builds no pure-Python wheel" >&2
      exit 1
    fi
    echo "no wheel of $req on the index: built $(cd "$work/built" && ls -t | head -n1) from its source"
  done
}
echo "downloading the wheels for CPython $target (extras: ${extras:-none}; torch left out)"
mapfile -t pinned <<<"$reqs"
download_or_build "${pinned[@]}"
# dependencies that only the target's markers ask for (pip resolved with this Python's)
missing=$(meta missing "$ROOT/pyproject.toml" "$extras" "$target" "$work/out")
if [ -n "$missing" ]; then
  echo "also downloading what Python $target needs besides: $(echo $missing)"
  mapfile -t more <<<"$missing"
  download_or_build "${more[@]}"
  missing=$(meta missing "$ROOT/pyproject.toml" "$extras" "$target" "$work/out")
  [ -z "$missing" ] || { echo "error: no wheel found for: $(echo $missing)" >&2; exit 1; }
fi
rm -f "$work/out/$(basename "$stub")"

# the sms wheel, built from a copy of this checkout's files (tracked and not ignored), not in place
echo "building the sms wheel"
if git -C "$ROOT" rev-parse --is-inside-work-tree >/dev/null 2>&1; then
  (cd "$ROOT" && git ls-files -z -co --exclude-standard | while IFS= read -r -d '' f; do
     if [ -e "$f" ]; then printf '%s\0' "$f"; fi; done | tar --null -T - -cf -) | tar -xf - -C "$work/src"
else
  tar -C "$ROOT" --exclude=.venv --exclude=runs --exclude=build --exclude=dist --exclude='*.egg-info' -cf - . \
    | tar -xf - -C "$work/src"
fi
"$PY" -m pip wheel -q --disable-pip-version-check --no-deps "$work/src" -w "$work/out" >"$work/build.log" 2>&1 \
  || { cat "$work/build.log" >&2; echo "error: the sms wheel did not build (above)" >&2; exit 1; }
sms_wheel=$(cd "$work/out" && ls sms-*.whl)

{
  echo "# made by scripts/offline_wheels.sh on $(date -u +%Y-%m-%d): CPython $target, manylinux x86_64 (glibc <= 2.28)"
  echo "# install: scripts/setup.sh --offline DIR (these, then the sms wheel with --no-deps: torch is the target's own)"
  echo "# python: $target"
  echo "# extras: ${extras:-none}"
  echo "# sms: $sms_wheel"
  meta requirements "$work/out"
} >"$work/out/requirements.txt"

wp_split "$work/out" "$part_mb"
mv "$work/out" "$out"
echo "$out: $(grep -c '\.whl$' "$out/MANIFEST.sha256") wheels ($(grep -c '\.part[0-9]*$' "$out/MANIFEST.sha256" || true) parts)," \
  "$(du -sh "$out" | cut -f1); install them there with: scripts/setup.sh --offline DIR"
