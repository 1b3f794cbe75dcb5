#!/usr/bin/env python3
"""Builds and runs the project's Dockerfile without a Docker engine, then checks the image.

This machine kind has the Docker client but no engine, so `docker build` cannot run here.
This script executes the Dockerfile's own instructions as faithfully as an engine-less host
allows, so that a change to the Dockerfile (a missing COPY, a runtime library the slim
image lacks, a data folder the non-root user cannot write) is caught:

  build stage    FROM rust:1.95-bookworm is stood in for by this host (Debian bookworm with
                 the same Rust toolchain; the script checks both). COPY copies exactly the
                 named paths into a scratch context, RUN runs there with WORKDIR as cwd.
  runtime stage  FROM debian:bookworm-slim is stood in for by `debootstrap --variant=minbase
                 bookworm` (the slim image's package set). RUN runs in a chroot of it,
                 COPY --from copies out of the build stage's scratch folder, ENV/USER/WORKDIR/
                 ENTRYPOINT/CMD/HEALTHCHECK are applied when the container is started.

Then it starts the "container" (ENTRYPOINT + CMD, as USER, in WORKDIR, with ENV, in the
chroot; the host's network, like `docker run --network host`), and checks:
  - the HEALTHCHECK command passes once the service is up, run as the image runs it;
  - the service writes its generated token into the VOLUME as the non-root user;
  - a real job on the bundled example (copied into the image) runs to `succeeded` and its
    result downloads as a glTF binary;
  - STOPSIGNAL stops the service cleanly (exit status 0) within 10 s.

Usage (as root; needs debootstrap, curl and network access to deb.debian.org):
  python3 tests/tools/dockerfile_check.py [--work DIR] [--port PORT] [--target-dir DIR]

--target-dir reuses a cargo target folder for the build stage (a symlink at the context's
`target`), so a second run does not rebuild every dependency. Exits 0 when every check
passed, 1 with one line naming the failed check otherwise.
"""

import argparse
import json
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
MIRROR = "http://deb.debian.org/debian"


class CheckFailed(Exception):
    pass


def log(msg):
    print(f"==> {msg}", flush=True)


def parse_dockerfile(path):
    """Returns the stages: [{"from": image, "name": alias, "steps": [(INSTR, args)]}]."""
    lines, buf = [], ""
    for raw in path.read_text().splitlines():
        line = raw.strip()
        if not buf and (not line or line.startswith("#")):
            continue
        if line.endswith("\\"):
            buf += line[:-1] + " "
            continue
        lines.append(buf + line)
        buf = ""
    stages = []
    for line in lines:
        instr, _, args = line.partition(" ")
        instr = instr.upper()
        if instr == "FROM":
            m = re.match(r"(\S+)(?:\s+AS\s+(\S+))?$", args.strip(), re.IGNORECASE)
            stages.append({"from": m.group(1), "name": m.group(2), "steps": []})
        else:
            stages[-1]["steps"].append((instr, args.strip()))
    return stages


def exec_form(args):
    """A JSON exec form (["a", "b"]) or a shell form string, as an argv."""
    if args.startswith("["):
        return json.loads(args)
    return ["/bin/sh", "-c", args]


def run(cmd, **kw):
    print("    $ " + " ".join(shlex.quote(c) for c in cmd), flush=True)
    subprocess.run(cmd, check=True, **kw)


def check_host_stands_in_for(image):
    m = re.match(r"rust:(\d+\.\d+)-bookworm$", image)
    if not m:
        raise CheckFailed(f"build stage FROM {image}: this check only stands in for rust:X.Y-bookworm")
    rustc = subprocess.run(["rustc", "--version"], capture_output=True, text=True).stdout
    if not rustc.startswith(f"rustc {m.group(1)}."):
        raise CheckFailed(f"build stage FROM {image}, but this host has {rustc.strip()}")
    if "VERSION_CODENAME=bookworm" not in Path("/etc/os-release").read_text():
        raise CheckFailed(f"build stage FROM {image}, but this host is not Debian bookworm")


def build_stage(stage, ctx, target_dir):
    check_host_stands_in_for(stage["from"])
    # The stage's filesystem root is the scratch folder; WORKDIR paths live under it.
    fs = ctx / "build-fs"
    shutil.rmtree(fs, ignore_errors=True)
    fs.mkdir(parents=True)
    workdir = fs
    for instr, args in stage["steps"]:
        log(f"build: {instr} {args}")
        if instr == "WORKDIR":
            workdir = fs / args.lstrip("/")
            workdir.mkdir(parents=True, exist_ok=True)
            if target_dir:
                (workdir / "target").symlink_to(Path(target_dir).resolve())
        elif instr == "COPY":
            *sources, dest = args.split()
            for src in sources:
                copy_into(ROOT / src, workdir, dest, several=len(sources) > 1)
        elif instr == "RUN":
            run(["/bin/sh", "-c", args], cwd=workdir)
        else:
            raise CheckFailed(f"build stage: {instr} is not handled by this check")
    return fs


def copy_into(src, workdir, dest, several):
    if not src.exists():
        raise CheckFailed(f"COPY {src.relative_to(ROOT)}: no such path in the build context")
    base = Path(dest) if dest.startswith("/") else workdir / dest
    if several or dest.endswith("/"):
        base.mkdir(parents=True, exist_ok=True)
        out = base / src.name if src.is_file() else base
    else:
        out = base
    if src.is_dir():
        shutil.copytree(src, out, dirs_exist_ok=True, symlinks=True)
    else:
        out.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(src, out)


def runtime_stage(stage, ctx, stages_fs):
    if stage["from"] != "debian:bookworm-slim":
        raise CheckFailed(f"runtime stage FROM {stage['from']}: only debian:bookworm-slim is stood in for")
    rootfs = ctx / "rootfs"
    stamp = ctx / "rootfs.debootstrapped"
    if not stamp.exists():
        shutil.rmtree(rootfs, ignore_errors=True)
        log("runtime: debootstrap --variant=minbase bookworm (stands in for debian:bookworm-slim)")
        run(["debootstrap", "--variant=minbase", "bookworm", str(rootfs), MIRROR],
            stdout=subprocess.DEVNULL)
        stamp.touch()
        # Keep a pristine copy so a second run starts from the base image again.
        run(["cp", "-a", str(rootfs), str(ctx / "rootfs.base")])
    else:
        shutil.rmtree(rootfs, ignore_errors=True)
        run(["cp", "-a", str(ctx / "rootfs.base"), str(rootfs)])
    shutil.copy2("/etc/resolv.conf", rootfs / "etc/resolv.conf")
    image = {"env": {}, "user": "root", "workdir": "/", "entrypoint": [], "cmd": [],
             "healthcheck": None, "stopsignal": "SIGTERM", "volumes": []}
    with mounted_proc(rootfs):
        for instr, args in stage["steps"]:
            log(f"runtime: {instr} {args[:100]}")
            if instr == "RUN":
                chroot(rootfs, image, exec_form(args), user="root" if image["user"] == "root" else image["user"])
            elif instr == "COPY":
                m = re.match(r"--from=(\S+)\s+(\S+)\s+(\S+)$", args)
                if not m:
                    raise CheckFailed(f"runtime COPY {args}: only COPY --from=STAGE SRC DEST is handled")
                src = stages_fs[m.group(1)] / m.group(2).lstrip("/")
                src = src.resolve()
                dest = rootfs / m.group(3).lstrip("/")
                dest.parent.mkdir(parents=True, exist_ok=True)
                if src.is_dir():
                    shutil.copytree(src, dest, dirs_exist_ok=True)
                else:
                    shutil.copy2(src, dest)
            elif instr == "USER":
                image["user"] = args
            elif instr == "WORKDIR":
                image["workdir"] = args
            elif instr == "ENV":
                image["env"].update(parse_env(args))
            elif instr == "VOLUME":
                image["volumes"] = exec_form(args) if args.startswith("[") else args.split()
            elif instr == "ENTRYPOINT":
                image["entrypoint"] = exec_form(args)
            elif instr == "CMD":
                image["cmd"] = exec_form(args)
            elif instr == "HEALTHCHECK":
                m = re.match(r"(.*?)\bCMD\s+(.*)$", args)
                image["healthcheck"] = m.group(2)
            elif instr == "STOPSIGNAL":
                image["stopsignal"] = args
            elif instr == "EXPOSE":
                image["expose"] = args
            else:
                raise CheckFailed(f"runtime stage: {instr} is not handled by this check")
    return rootfs, image


def parse_env(args):
    out = {}
    for token in shlex.split(args):
        key, _, value = token.partition("=")
        out[key] = value
    return out


class mounted_proc:
    def __init__(self, rootfs):
        self.proc = rootfs / "proc"

    def __enter__(self):
        self.proc.mkdir(exist_ok=True)
        subprocess.run(["mount", "-t", "proc", "proc", str(self.proc)], check=True)
        return self

    def __exit__(self, *exc):
        subprocess.run(["umount", "-l", str(self.proc)], check=False)


def chroot_argv(rootfs, image, argv, user):
    env = {"PATH": "/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin",
           "HOME": "/root" if user == "root" else image["workdir"], **image["env"]}
    spec = [] if user == "root" else [f"--userspec={uid_of(rootfs, user)}"]
    env_args = [f"{k}={v}" for k, v in env.items()]
    # cd into WORKDIR inside the chroot, as the engine would set the container's cwd.
    inner = ["/bin/sh", "-c", 'cd "$0" && exec "$@"', image["workdir"], *argv]
    return ["chroot", *spec, str(rootfs), "/usr/bin/env", "-i", *env_args, *inner]


def chroot(rootfs, image, argv, user, **kw):
    run(chroot_argv(rootfs, image, argv, user), **kw)


def uid_of(rootfs, user):
    for line in (rootfs / "etc/passwd").read_text().splitlines():
        fields = line.split(":")
        if fields[0] == user or fields[2] == user:
            return f"{fields[2]}:{fields[3]}"
    raise CheckFailed(f"USER {user}: no such user in the image's /etc/passwd")


def start_container(rootfs, image, port, ctx):
    env = dict(image["env"])
    if "RIGTRANSFER_LISTEN" in env:
        env["RIGTRANSFER_LISTEN"] = f"127.0.0.1:{port}"
    image = {**image, "env": env}
    argv = image["entrypoint"] + image["cmd"]
    logf = open(ctx / "container.log", "w")
    cmd = chroot_argv(rootfs, image, argv, image["user"])
    log("start: " + " ".join(argv) + f" as {image['user']} (listening on 127.0.0.1:{port})")
    return subprocess.Popen(cmd, stdout=logf, stderr=subprocess.STDOUT), image


def health(rootfs, image, port):
    probe = image["healthcheck"].replace("8080", str(port))
    argv = ["/bin/sh", "-c", probe]
    res = subprocess.run(chroot_argv(rootfs, image, argv, image["user"]), capture_output=True)
    return res.returncode == 0


def http(url, token, data=None, headers=None):
    req = urllib.request.Request(url, data=data, headers={"Authorization": f"Bearer {token}", **(headers or {})})
    with urllib.request.urlopen(req, timeout=30) as r:
        return r.status, r.read()


def submit_example(rootfs, port, token):
    ex = rootfs / "usr/share/rigtransfer/examples/ict"
    parts = {"source": "source_rig.glb", "source_landmarks": "source_landmarks.json",
             "target": "target.glb", "target_landmarks": "target_landmarks.json"}
    boundary = "dockerfilecheckboundary"
    body = b""
    for name, file in parts.items():
        data = (ex / file).read_bytes()
        body += (f"--{boundary}\r\nContent-Disposition: form-data; name=\"{name}\"; filename=\"{file}\"\r\n"
                 f"Content-Type: application/octet-stream\r\n\r\n").encode() + data + b"\r\n"
    body += f"--{boundary}--\r\n".encode()
    status, reply = http(f"http://127.0.0.1:{port}/v1/jobs", token, body,
                         {"Content-Type": f"multipart/form-data; boundary={boundary}"})
    if status != 202:
        raise CheckFailed(f"POST /v1/jobs answered {status}")
    return json.loads(reply)["id"]


def check_container(rootfs, image, port, ctx):
    proc, image = start_container(rootfs, image, port, ctx)
    try:
        deadline = time.time() + 60
        while not health(rootfs, image, port):
            if proc.poll() is not None:
                raise CheckFailed(f"the container exited with {proc.returncode} before it was healthy "
                                  f"(log: {ctx / 'container.log'})")
            if time.time() > deadline:
                raise CheckFailed("HEALTHCHECK did not pass within 60 s")
            time.sleep(0.5)
        log("HEALTHCHECK passes")
        volume = image["volumes"][0] if image["volumes"] else image["workdir"]
        token_file = rootfs / volume.lstrip("/") / "api-token"
        if not token_file.is_file():
            raise CheckFailed(f"no generated token at {volume}/api-token")
        owner = token_file.stat().st_uid
        if owner == 0:
            raise CheckFailed(f"{volume}/api-token is owned by root: the service did not run as USER")
        token = token_file.read_text().strip()
        log(f"token generated in the volume by uid {owner}")
        job = submit_example(rootfs, port, token)
        deadline = time.time() + 300
        while True:
            _, body = http(f"http://127.0.0.1:{port}/v1/jobs/{job}", token)
            state = json.loads(body)["state"]
            if state in ("succeeded", "failed", "canceled"):
                break
            if time.time() > deadline:
                raise CheckFailed(f"job {job} still {state} after 300 s")
            time.sleep(0.5)
        if state != "succeeded":
            raise CheckFailed(f"job {job} ended {state}: {body.decode()[:300]}")
        _, glb = http(f"http://127.0.0.1:{port}/v1/jobs/{job}/result", token)
        if glb[:4] != b"glTF":
            raise CheckFailed("the result is not a glTF binary")
        log(f"job {job} succeeded in the image; result {len(glb)} bytes")
        proc.send_signal(getattr(signal, image["stopsignal"]))
        try:
            rc = proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            raise CheckFailed(f"{image['stopsignal']} did not stop the service within 10 s")
        if rc != 0:
            raise CheckFailed(f"after {image['stopsignal']} the service exited with {rc}")
        log(f"{image['stopsignal']} stops the service with exit status 0")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", default="/tmp/rigtransfer-dockerfile-check")
    ap.add_argument("--port", type=int, default=18080)
    ap.add_argument("--target-dir", help="cargo target folder to reuse for the build stage")
    a = ap.parse_args()
    ctx = Path(a.work)
    ctx.mkdir(parents=True, exist_ok=True)
    try:
        if os.geteuid() != 0:
            raise CheckFailed("run as root (chroot and debootstrap need it)")
        if not shutil.which("debootstrap"):
            raise CheckFailed("debootstrap is not installed (apt-get install -y debootstrap)")
        stages = parse_dockerfile(ROOT / "Dockerfile")
        if len(stages) != 2:
            raise CheckFailed(f"expected a build stage and a runtime stage, found {len(stages)} stages")
        build_fs = build_stage(stages[0], ctx, a.target_dir)
        rootfs, image = runtime_stage(stages[1], ctx, {stages[0]["name"]: build_fs})
        if image["user"] in ("root", "0"):
            raise CheckFailed("the runtime image runs as root")
        if not image["healthcheck"]:
            raise CheckFailed("the runtime image has no HEALTHCHECK")
        with mounted_proc(rootfs):
            check_container(rootfs, image, a.port, ctx)
    except CheckFailed as e:
        print(f"dockerfile check FAILED: {e}", file=sys.stderr)
        return 1
    except subprocess.CalledProcessError as e:
        print(f"dockerfile check FAILED: {e}", file=sys.stderr)
        return 1
    print("dockerfile check passed: build stage, runtime stage, healthcheck, non-root volume, a job, clean stop")
    return 0


if __name__ == "__main__":
    sys.exit(main())
