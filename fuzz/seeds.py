#!/usr/bin/python3
"""Seed corpora and the dictionary of the fuzz targets (README.md), from the repository's own
examples and schemas, so that they follow the formats as those change.

    fuzz/seeds.py OUT     writes OUT/seeds/<target>/* and OUT/shearcell.dict

The seeds: the examples, and fuzz/regressions/<target>/*, inputs that once broke a target.

Seeds are rewritten every time; the corpora libFuzzer grows live beside them
(OUT/corpus/<target>) and are kept.
"""
import glob
import hashlib
import json
import os
import shutil
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def load(path):
    with open(os.path.join(ROOT, path), encoding="utf-8") as f:
        return json.load(f)


def text(value):
    return json.dumps(value, indent=1).encode()


def scene_seeds():
    for path in sorted(glob.glob(os.path.join(ROOT, "examples", "*.json"))):
        with open(path, "rb") as f:
            yield f.read()
    yield text(load("proto/examples/create_request.json"))
    yield text(load("proto/examples/messages/submit.json")["body"])
    for path in sorted(glob.glob(os.path.join(ROOT, "proto/examples/run_*.json"))):
        yield text(json.load(open(path, encoding="utf-8"))["spec"]["scene"])
    yield b"{}"


def control_seeds():
    yield text(load("proto/examples/control_patch.json"))
    control = load("proto/examples/messages/control.json")["body"]
    yield text(control["control"])
    yield text(control["source"]["patch"])
    for path in sorted(glob.glob(os.path.join(ROOT, "proto/examples/run_*.json"))):
        yield text(json.load(open(path, encoding="utf-8"))["spec"]["control"])
    for patch in ({"pressure": 2.5}, {"gravity": 0.1, "inertial_number": None},
                  {"inertial_number": 0.01, "wall_velocity": None}, {}):
        yield text(patch)


def envelope_seeds():
    headers = []
    for path in sorted(glob.glob(os.path.join(ROOT, "proto/examples/messages/*.json"))):
        message = json.load(open(path, encoding="utf-8"))
        headers.append(message["header"])
        yield json.dumps(message["header"]).encode() + b"\0" + json.dumps(message["body"]).encode()
    # The run requests without an example of their own, on a header of the examples.
    header = dict(headers[0], run="r-3f9a0c1b2d4e", seq=7)
    patch = {"control": load("proto/examples/control_patch.json"), "if_generation": 1}
    for kind, body in (("get/v1", {}), ("get_state/v1", {}), ("patch/v1", patch),
                       ("pause/v1", {}), ("resume/v1", {}), ("cancel/v1", {}),
                       ("delete/v1", {}), ("profile/v1", {}), ("get_snapshot/v1", {}),
                       ("list_files/v1", {})):
        yield json.dumps(dict(header, type=kind)).encode() + b"\0" + json.dumps(body).encode()


def schema_words():
    """Property names and enum strings of every schema, as dictionary entries."""
    words = set()

    def walk(node):
        if isinstance(node, dict):
            for key, value in node.items():
                if key == "properties" and isinstance(value, dict):
                    words.update(value)
                if key in ("enum", "const"):
                    for v in value if isinstance(value, list) else [value]:
                        if isinstance(v, str):
                            words.add(v)
                walk(value)
        elif isinstance(node, list):
            for item in node:
                walk(item)

    paths = glob.glob(os.path.join(ROOT, "proto/*.schema.json"))
    paths += glob.glob(os.path.join(ROOT, "proto/messages/*.schema.json"))
    for path in sorted(paths):
        walk(json.load(open(path, encoding="utf-8")))
    return sorted(words)


def write_seeds(directory, seeds):
    shutil.rmtree(directory, ignore_errors=True)
    os.makedirs(directory)
    for data in seeds:
        name = hashlib.sha1(data).hexdigest()
        with open(os.path.join(directory, name), "wb") as f:
            f.write(data)


def main():
    out = sys.argv[1]
    targets = {"scene_reader": scene_seeds(), "control_patch": control_seeds(),
               "zmq_envelope": envelope_seeds()}
    for target, seeds in targets.items():
        seeds = list(seeds)
        # Inputs that once broke a target (fuzz/regressions/<target>/): tried on every run.
        for path in sorted(glob.glob(os.path.join(ROOT, "fuzz", "regressions", target, "*"))):
            with open(path, "rb") as f:
                seeds.append(f.read())
        write_seeds(os.path.join(out, "seeds", target), seeds)
        os.makedirs(os.path.join(out, "corpus", target), exist_ok=True)
    with open(os.path.join(ROOT, "fuzz", "json.dict"), encoding="utf-8") as f:
        dictionary = f.read()
    words = "".join('"\\"%s\\""\n' % w.replace("\\", "\\\\").replace('"', '\\"')
                    for w in schema_words())
    with open(os.path.join(out, "shearcell.dict"), "w", encoding="utf-8") as f:
        f.write(dictionary + "\n# The schemas' property names and enum values (fuzz/seeds.py).\n"
                + words)


if __name__ == "__main__":
    main()
