"""The scene file reference, docs/scene.md, generated from the pydantic models of the schema.

Every table and key comes from :class:`mfsim.config.schema.Scene`'s JSON Schema (the same one
``mfsim schema`` prints): names, types, bounds, defaults and each field's ``description``, so the
page cannot drift from the code. A test fails when docs/scene.md differs from :func:`render`.

    python -m mfsim.config.reference -o docs/scene.md      # regenerate
    python -m mfsim.config.reference --check docs/scene.md # exit 1 if it is stale
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from mfsim.config.schema import Scene

#: A scene with every key (commented where a key has no default value to show), written out
#: at the top of the page; tests check that it validates and names every key of the schema.
EXAMPLE = """\
# reference scene: every key, with its default value
[simulation]
solver = "ddr"                 # "ddr": multi-fluid double density relaxation; "sph": the SPH baseline
dimensions = 3                 # 2 or 3
time_step = "fixed"            # "fixed": every step dt; "adaptive": each step as long as the flow allows
dt = 0.2                       # time step (scene time units); with "adaptive": the largest step
steps = 400                    # number of steps; or end_time = T (steps = round(T / dt)); default 400
# end_time = 80.0              # instead of steps; required with "adaptive" (which takes no steps)
# cfl = 0.4                    # "adaptive" only: largest displacement per step, fraction of h (0..1]
kernel_radius = 1.0            # h, the interaction radius
gravity = [0.0, -0.02, 0.0]    # default: -0.02 along the second axis (y up)
seed = 0                       # seeds the block jitter (numpy PCG64)
neighbour_skin = 0.1           # Verlet skin, fraction of h (0..1); 0 rebuilds the lists every pass
order = "parallel"             # "parallel": slab sweeps on all threads; "sequential": the reference order
threads = "auto"               # "auto": fewer threads while other processes hold the cores; or an integer

[ddr]
stiffness = 0.004              # k, Sakamoto eq. (3)
near_stiffness = 0.01          # k_near, Sakamoto eq. (4)
interface_strength = 0.3       # k_interface, Sakamoto eq. (5); default 0.0 (no interface pass)
gravity_scaling = "rest_density"   # g_L = g rho0_L / reference_density; or "uniform"
# reference_density = 10.0     # rho0_ref; default: the densest fluid's rest_density
particle_mass = "unit"         # "unit": the paper's equal masses; "density": masses from
                               # [[fluids]] density, uniform gravity (docs/method.md (M20))

[[ddr.interface_pairs]]        # optional per-pair k_interface (overrides interface_strength)
fluids = ["water", "oil"]
strength = 0.5

[sph]                          # the SPH baseline's parameters (solver = "sph"); "ddr" ignores them
stiffness = 20.0               # k, MSKG05 eq. (7)
density = "mass"               # "mass": MSKG05 eq. (2); "number": Solenthaler-Pajarola 2008
viscosity = 0.0                # mu, MSKG05 eq. (9): one value, or per fluid: {water = 3.5, oil = 10}
surface_tension = 0.0          # sigma_s, MSKG05 eq. (12): one value or per fluid
interface_tension = 0.0        # sigma_i between every two fluids, MSKG05 eq. (11)
normal_threshold = 0.2         # tension acts where |n| > normal_threshold / h
particle_mass = "spacing"      # m_f = rho0_f spacing^d; "lattice": m_f = rho0_f / lattice kernel sum
# spacing = 0.5                # spacing of the mass rule; default: each fluid's first block's spacing
# rest_density = {oil = 1.2}   # per-fluid rho0 override; default: [[fluids]] rest_density
wall_restitution = 0.0         # 0: inelastic, free-slip walls

[[sph.interface_pairs]]        # optional per-pair sigma_i (overrides interface_tension)
fluids = ["water", "oil"]
tension = 0.5

[domain]                       # required: the box container
min = [0.0, 0.0, 0.0]
max = [20.0, 30.0, 4.0]
open = []                      # open sides (outflow): any of "x_min", "x_max", "y_min", "y_max",
                               # and "z_min", "z_max" in 3D; default [] = closed box
walls = "projection"           # closed sides: "projection" (clamp only) or "density" (M22)

[[fluids]]                     # required, one or more (at most 255); label = position in this list
name = "water"                 # required; letters, digits, _ . + -
rest_density = 10.0            # rho0, kernel-sum units of Sakamoto eq. (1)
density = 1000.0               # mass density: particle_mass = "density" and the SPH baseline's
                               # rho0; default: rest_density
tension = 1.0                  # k_tension, Sakamoto eqs. (3)-(4)
viscosity = 0.0                # alpha (linear), Sakamoto eq. (7)
quadratic_viscosity = 0.0      # beta (quadratic), Sakamoto eq. (7)
color = [0.12, 0.47, 0.71]     # RGB in [0, 1] for meshes and previews; default from a palette

[[fluids]]
name = "oil"
rest_density = 7.0

[[blocks]]                     # required, one or more; a later block replaces earlier ones it overlaps
fluid = "water"                # required: a fluid's name
shape = "box"                  # "box" (min, max) or "sphere" (center, radius)
min = [1.0, 1.0, 1.0]
max = [19.0, 10.0, 3.0]
spacing = 0.5                  # lattice spacing; default h / 2
velocity = [0.0, 0.0, 0.0]     # initial velocity; default zero
jitter = 0.0                   # random offset per particle, fraction of spacing (0..0.5)

[[blocks]]
fluid = "oil"
shape = "sphere"
center = [10.0, 5.0, 2.0]
radius = 1.5

[[obstacles]]                  # optional solids that particles collide with
shape = "sphere"               # "sphere" (center, radius), "box" (min, max), "plane" (point, normal), "mesh" (file)
center = [10.0, 15.0, 2.0]
radius = 1.0
friction = 0.0                 # fraction of tangential velocity lost on contact (0..1)
restitution = 0.0              # fraction of normal velocity bounced back (0..1)

[[obstacles]]
shape = "box"
min = [2.0, 20.0, 0.0]
max = [6.0, 22.0, 4.0]

[[obstacles]]
shape = "plane"                # the solid is behind the plane; normal points into the fluid side
point = [0.0, 0.5, 0.0]
normal = [0.0, 1.0, 0.0]

[[obstacles]]
shape = "mesh"                 # a closed triangle mesh (3D only; docs/obstacles.md)
file = "meshes/torus.obj"      # OBJ, STL or PLY, relative to the scene file
scale = 1.0                    # factor on the file's coordinates
translate = [10.0, 2.0, 2.0]   # added after scaling
# sdf_spacing = 0.25           # its signed distance grid's spacing; default h/4

[[emitters]]                   # optional openings that pour particles in as the run goes
fluid = "water"                # required: a fluid's name
shape = "disc"                 # "disc" (center, radius; a segment in 2D) or "rect" (center, size)
center = [4.0, 25.0, 2.0]      # required; the opening lies inside the domain
direction = [1.0, 0.0, 0.0]    # required: the flow's direction (any non-zero length)
radius = 0.8
speed = 1.5                    # required: > 0; speed / spacing layers per time unit
spacing = 0.5                  # default: the fluid's first block's spacing, else h / 2
start = 0.0                    # time of the first layer
end = 20.0                     # no layer from this time on; default: the end of the run

[[emitters]]
fluid = "oil"
shape = "rect"
center = [15.0, 28.0, 2.0]
direction = [0.0, -1.0, 0.0]
size = [2.0, 1.5]              # widths across the flow: the other axes in order (here x, z)
speed = 1.0

[output]
path = "out.h5"                # the command line's -o overrides it
every = 10                     # steps per stored frame (the last step is always stored)
# interval = 2.0               # "adaptive" only, instead of every: simulated time between frames
precision = "float32"          # or "float64": type of stored positions and velocities
velocities = true              # store velocities in each frame
checkpoint_every = 50          # steps per checkpoint (0: only at step 0, on SIGINT/SIGTERM, at the end)
"""

INTRO = """\
A scene is a TOML file. Unknown keys are errors, types are strict (`dt = "0.1"` is rejected,
`dt = 1` is fine), and every vector (positions, corners, velocities, gravity) has
`simulation.dimensions` entries. Blocks must lie inside the domain. Lattices are
cell-centred and centred in their box (a block touching a wall keeps half a spacing from it); a
sphere's lattice has a particle at its centre. `mfsim validate scene.toml` checks a scene
without running it, and `mfsim schema` prints the JSON Schema these tables are generated from
(for editors: `#:schema ./scene.schema.json` as a scene's first line in Taplo / Even Better
TOML). Equation numbers refer to [the method](method.md).
"""


def _md(text: str) -> str:
    """Docstring or description text as one markdown table cell."""
    text = " ".join(str(text).replace("``", "`").split())
    return text.replace("|", "\\|")


def _number(p: dict, word: str) -> str:
    lo, hi = p.get("minimum"), p.get("maximum")
    if "exclusiveMinimum" in p:
        return f"{word} > {p['exclusiveMinimum']:g}"
    if lo is not None and hi is not None:
        return f"{word} in [{lo:g}, {hi:g}]"
    if lo is not None:
        return f"{word} >= {lo:g}"
    return word


def _type(p: dict, defs: dict) -> str:
    """A JSON Schema property as a short type description."""
    if "$ref" in p:
        return "table"
    if "anyOf" in p:
        alts = [a for a in p["anyOf"] if a.get("type") != "null"]
        return " or ".join(_type(a, defs) for a in alts)
    if "enum" in p:
        return " or ".join(json.dumps(v) for v in p["enum"])
    kind = p.get("type")
    if kind == "number":
        return _number(p, "number")
    if kind == "integer":
        return _number(p, "integer")
    if kind == "boolean":
        return "boolean"
    if kind == "string":
        parts = []
        if "pattern" in p:
            parts.append(f"matching `{p['pattern']}`")
        if "maxLength" in p:
            parts.append(f"{p.get('minLength', 0)} to {p['maxLength']} characters")
        elif p.get("minLength", 0) > 0:
            parts.append("not empty")
        return "string" + (f" ({', '.join(parts)})" if parts else "")
    if kind == "array":
        items = p.get("items", {})
        if "$ref" in items:
            return "array of tables"
        inner = _type(items, defs)
        for word in ("number", "string", "integer"):
            if inner.startswith(word):
                inner = word + "s" + inner[len(word) :]
        if "enum" in items:
            inner = "names from " + inner.replace(" or ", ", ")
        out = f"array of {inner}"
        n_lo, n_hi = p.get("minItems"), p.get("maxItems")
        if n_lo is not None and n_lo == n_hi:
            out += f", {n_lo} entries"
        if p.get("uniqueItems"):
            out += ", each at most once"
        return out
    if kind == "object":
        return f"table of fluid name = {_type(p.get('additionalProperties', {}), defs)}"
    return kind or "any"


def _default(key: str, p: dict, required: list[str]) -> str:
    if key in required:
        return "required"
    if "default" not in p:
        return "`[]`" if p.get("type") == "array" else "see below"
    v = p["default"]
    if v is None:
        return "unset"
    if isinstance(v, bool):
        return f"`{str(v).lower()}`"
    return f"`{json.dumps(v)}`"


def _tables() -> list[tuple[str, str, dict]]:
    """(TOML header, $defs name, model schema) of every table, in file order."""
    schema = Scene.model_json_schema()
    defs = schema["$defs"]
    out: list[tuple[str, str, dict]] = []

    def visit(header_path: str, prop: dict) -> None:
        if "$ref" in prop:
            name, header = prop["$ref"].split("/")[-1], f"[{header_path}]"
        elif prop.get("type") == "array" and "$ref" in prop.get("items", {}):
            name, header = prop["items"]["$ref"].split("/")[-1], f"[[{header_path}]]"
        else:
            return
        model = defs[name]
        out.append((header, name, model))
        for key, sub in model["properties"].items():
            visit(f"{header_path}.{key}", sub)

    for key, prop in schema["properties"].items():
        visit(key, prop)
    return out


def table_keys() -> dict[str, list[str]]:
    """{TOML header: its keys}, for every table of the schema (tests compare the example)."""
    return {
        header: [
            k
            for k, p in model["properties"].items()
            if not ("$ref" in p or "$ref" in p.get("items", {}))
        ]
        for header, _, model in _tables()
    }


def render() -> str:
    """The text of docs/scene.md."""
    defs = Scene.model_json_schema()["$defs"]
    required_top = Scene.model_json_schema().get("required", [])
    lines = [
        "# Scene file reference",
        "",
        "<!-- generated from mfsim/config/schema.py by "
        "`python -m mfsim.config.reference -o docs/scene.md`; do not edit by hand -->",
        "",
        INTRO,
        "## Every key at once",
        "",
        "```toml",
        EXAMPLE.rstrip("\n"),
        "```",
        "",
        "## Tables",
        "",
    ]
    for header, _, model in _tables():
        top = header.strip("[]").split(".")[0]
        where = "required" if top in required_top and "." not in header else "optional"
        where += " table" if header.startswith("[[") is False else " array of tables"
        text = _md(model.get("description", ""))
        if text.startswith(f"`{header}`:"):  # the model docstrings open with their header
            text = text[len(header) + 3 :].strip()
        lines += [f"### `{header}`", "", f"{where.capitalize()}: {text}", ""]
        keys = [
            (k, p)
            for k, p in model["properties"].items()
            if not ("$ref" in p or "$ref" in p.get("items", {}))
        ]
        subs = [k for k, p in model["properties"].items() if k not in dict(keys)]
        if keys:
            lines += ["| key | type | default | description |", "|---|---|---|---|"]
            req = model.get("required", [])
            for k, p in keys:
                lines.append(
                    f"| `{k}` | {_md(_type(p, defs))} | {_default(k, p, req)} | "
                    f"{_md(p.get('description', ''))} |"
                )
            lines.append("")
        for k in subs:
            desc = _md(model["properties"][k].get("description", ""))
            lines += [f"`[[{header.strip('[]')}.{k}]]`: {desc} (below)", ""]
    return "\n".join(lines).rstrip("\n") + "\n"


def schema_json() -> str:
    """The JSON Schema of the scene format, as ``mfsim schema`` prints it."""
    return json.dumps(Scene.model_json_schema(), indent=2)


def write_schema(output: str) -> Path:
    """Write :func:`schema_json` to the file ``output`` (``mfsim schema -o``); refuses a folder,
    a name not ending in .json and an existing file that is not JSON (InputError naming -o)."""
    from mfsim.errors import InputError
    from mfsim.io.files import write_atomic

    text = schema_json()
    p = Path(output)
    if p.is_dir():
        raise InputError(
            f"-o {output}: is a folder; give a file name such as "
            f"{(p / 'scene.schema.json').as_posix()}"
        )
    if p.suffix.lower() != ".json":
        raise InputError(f"-o {output}: the schema is JSON; give a file name ending in .json")
    if p.exists() and not _is_json(p):
        raise InputError(
            f"-o {output}: exists and is not a JSON file; move it or give another name"
        )
    write_atomic(p, (text + "\n").encode(), "-o")
    return p


def _is_json(p: Path) -> bool:
    try:
        json.loads(p.read_text(encoding="utf-8"))
        return True
    except (OSError, ValueError):
        return False


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", type=Path, help="write here (default: standard output)")
    ap.add_argument(
        "--check",
        type=Path,
        metavar="PATH",
        help="exit 1 if PATH differs from what would be generated",
    )
    args = ap.parse_args(argv)
    text = render()
    if args.check is not None:
        current = args.check.read_text(encoding="utf-8") if args.check.exists() else ""
        if current != text:
            print(
                f"{args.check} is stale: run python -m mfsim.config.reference -o {args.check}",
                file=sys.stderr,
            )
            return 1
        return 0
    if args.output is not None:
        args.output.write_text(text, encoding="utf-8")
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
