#!/usr/bin/env bash
# Install ufmd on the rig PC: the package in its own virtual environment (/opt/ufmd/venv), the
# configuration in /etc/ufmd/ (kept if present), the service user and the operators' group, the
# operator socket's directory, the udev rule and the unit, enabled (not started). README.md, "Run it on the rig".
#
#   sudo systemd/install.sh                install and enable
#   systemd/install.sh --dry-run           print every step, change nothing
#   systemd/install.sh --destdir DIR       install the files under DIR (as a package build does)
#                                          and print the steps that act on the running system
# DESTDIR in the environment works as --destdir (make install DESTDIR=...).
set -euo pipefail

repo=$(cd "$(dirname "$0")/.." && pwd)
venv=/opt/ufmd/venv  # ExecStart= in ufmd.service names this path
python=${PYTHON:-python3}
destdir=${DESTDIR:-}
dry_run=0

usage() { sed -n '2,10p' "$0" | sed 's/^# \{0,1\}//'; exit "$1"; }
while [ $# -gt 0 ]; do
    case $1 in
        --dry-run) dry_run=1 ;;
        --destdir) [ $# -ge 2 ] || usage 2; destdir=$2; shift ;;
        -h|--help) usage 0 ;;
        *) echo "install.sh: unknown option $1" >&2; usage 2 ;;
    esac
    shift
done

# A file step: printed, and done unless --dry-run.
step() { printf '+ %s\n' "$*"; [ "$dry_run" = 1 ] || "$@"; }
# A step on the running system (users, venv, udev, systemd): only without --destdir and --dry-run.
system_step() {
    if [ -n "$destdir" ] || [ "$dry_run" = 1 ]; then printf 'would run: %s\n' "$*"; else printf '+ %s\n' "$*"; "$@"; fi
}

system_step "$python" -m venv "$venv"
system_step "$venv/bin/python" -m pip install --quiet --upgrade pip
system_step "$venv/bin/python" -m pip install --quiet --upgrade "$repo"

step install -D -m 0644 "$repo/systemd/ufmd.sysusers" "$destdir/etc/sysusers.d/ufmd.conf"
step install -D -m 0644 "$repo/systemd/ufmd.tmpfiles" "$destdir/etc/tmpfiles.d/ufmd.conf"
step install -D -m 0644 "$repo/systemd/60-ufmd.rules" "$destdir/etc/udev/rules.d/60-ufmd.rules"
step install -D -m 0644 "$repo/systemd/ufmd.service" "$destdir/etc/systemd/system/ufmd.service"
if [ -e "$destdir/etc/ufmd/ufmd.toml" ]; then
    echo "keep $destdir/etc/ufmd/ufmd.toml (already there)"
else
    step install -D -m 0644 "$repo/systemd/ufmd-sim.toml" "$destdir/etc/ufmd/ufmd.toml"
fi

system_step systemd-sysusers /etc/sysusers.d/ufmd.conf
system_step systemd-tmpfiles --create /etc/tmpfiles.d/ufmd.conf
system_step udevadm control --reload
system_step udevadm trigger --action=change --name-match=cpu_dma_latency
system_step "$venv/bin/ufmd" check-config /etc/ufmd/ufmd.toml
system_step systemctl daemon-reload
system_step systemctl enable ufmd.service
system_step systemctl try-restart ufmd.service

echo "next: set [hal] backend in /etc/ufmd/ufmd.toml for the rig, then: systemctl start ufmd; journalctl -u ufmd -f"
