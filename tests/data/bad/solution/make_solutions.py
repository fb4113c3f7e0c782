"""Write the malformed solution files of this folder (run once; the .npz files are committed).

Each is a small valid solution file (3 knots of RH5 `fixed-arms` standing) with one thing
broken; ../manifest.toml says what `rh5opt report` must answer to each.
"""

import io
import json
import zipfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).parent
NX, NU = 22 + 21, 15


def valid() -> dict:
    x = np.zeros(NX)
    x[6] = 1.0  # unit quaternion
    wrench = [0.0, 0.0, 320.0, 0.0, 0.0, 0.0]
    return {
        "format": np.array("rh5opt.solution"), "version": np.array(1),
        "case": np.array("bad"), "status": np.array("converged"),
        "robot_spec": np.array(json.dumps({"name": "rh5", "variant": "fixed-arms"})),
        "knot_kinds": np.array(json.dumps(["contact", "contact", "terminal"])),
        "info": np.array("{}"),
        "times": np.array([0.0, 0.03, 0.06]), "xs": np.tile(x, (3, 1)), "us": np.zeros((2, NU)),
        "contacts": np.ones((3, 2), dtype=bool), "wrenches": np.tile(wrench, (3, 2, 1)),
        "converged": np.array(True), "cost": np.array(1.0), "iterations": np.array(3),
    }


def save(name: str, payload: dict) -> None:
    buffer = io.BytesIO()
    np.savez(buffer, **payload)
    (HERE / name).write_bytes(buffer.getvalue())


def main() -> None:
    (HERE / "garbage.npz").write_text("this is not a zip archive\n")
    full = valid()
    buffer = io.BytesIO()
    np.savez(buffer, **full)
    (HERE / "truncated.npz").write_bytes(buffer.getvalue()[: len(buffer.getvalue()) // 2])
    save("missing-fields.npz", {k: v for k, v in full.items() if k not in ("xs", "wrenches")})
    save("wrong-format.npz", {**full, "format": np.array("somebody.else")})
    save("newer-version.npz", {**full, "version": np.array(99)})
    save("xs-wrong-shape.npz", {**full, "xs": np.zeros((2, NX))})
    save("robot-spec-not-json.npz", {**full, "robot_spec": np.array("{name: rh5")})
    save("unknown-knot-kind.npz", {**full, "knot_kinds": np.array(json.dumps(["contact", "hover", "terminal"]))})
    save("xs-nan.npz", {**full, "xs": np.full((3, NX), np.nan)})
    save("times-decreasing.npz", {**full, "times": np.array([0.0, 0.06, 0.03])})
    save("unknown-robot.npz", {**full, "robot_spec": np.array(json.dumps({"name": "rh6"}))})
    save("wrong-robot-size.npz", {**full, "robot_spec": np.array(json.dumps({"name": "rh5", "variant": "full"}))})
    save("pickled-object.npz", {**full, "info": np.array([{"a": 1}], dtype=object)})
    with zipfile.ZipFile(HERE / "not-npy-inside.npz", "w") as z:
        z.writestr("times.npy", "plain text, not an array")


if __name__ == "__main__":
    main()
