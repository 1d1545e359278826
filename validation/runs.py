"""What the validation scripts share: one scene run by `shearcell simulate` into its own
directory, the machine's CPU model for their reports, and the findings written by hand that
a regenerated report keeps. Standard library only."""
import json
import os
import platform
import subprocess


def simulate(cli, out, scene, ok_codes=(0,)):
    """Runs `scene` in OUT/<scene name>/ and returns (directory, summary or None, output); the
    summary is None when the exit code is not in `ok_codes`."""
    directory = os.path.join(out, scene["name"])
    os.makedirs(directory, exist_ok=True)
    path = os.path.join(directory, "scene.json")
    with open(path, "w") as f:
        json.dump(scene, f, indent=2)
    done = subprocess.run([cli, "simulate", path, "--out", directory, "-q"],
                          capture_output=True, text=True)
    if done.returncode not in ok_codes:
        return directory, None, done.stdout + done.stderr
    with open(os.path.join(directory, "summary.json")) as f:
        return directory, json.load(f), done.stdout


def cpu_model():
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def findings_section(name):
    """The lines of a report's "## Findings" from validation/NAME (written by people from the
    report's numbers, kept next to the scripts so that regenerating the report keeps them);
    none when the file does not exist."""
    path = os.path.join(os.path.dirname(os.path.abspath(__file__)), name)
    if not os.path.exists(path):
        return []
    with open(path) as f:
        return ["## Findings", "", f.read().strip(), ""]
