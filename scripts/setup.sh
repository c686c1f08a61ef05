#!/usr/bin/env bash
# Set up a fresh Debian machine: headless-rendering libraries and .venv/.
# Idempotent: a second run only checks what is there.
set -euo pipefail
cd "$(dirname "$0")/.."

DEB_PKGS=(libegl1 libgl1-mesa-dri libosmesa6)
# apt_install WHAT CONSEQUENCE PKG...: install the missing Debian packages when root,
# else say which command to run and what fails until then.
apt_install() {
  local what=$1 consequence=$2 missing=() p
  shift 2
  for p in "$@"; do
    dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p")
  done
  [ ${#missing[@]} -eq 0 ] && return 0
  if [ "$(id -u)" = 0 ]; then
    echo "setup: installing ${missing[*]} ($what)"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
  else
    echo "setup: not root, cannot install ${missing[*]}; run: sudo apt-get install ${missing[*]}" >&2
    echo "setup: continuing; $consequence" >&2
  fi
}
apt_install "headless MuJoCo rendering" \
  "rendering tasks (robosuite, pointmaze) will fail until then" "${DEB_PKGS[@]}"

PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  echo "setup: creating .venv with $($PY --version)"
  "$PY" -m venv .venv
fi
# constraints.txt pins every dependency (torch 2.13.0 CPU build, mujoco < 3.10, numpy < 2).
# LATENTNN_EXTRAS: the optional groups to install (scripts/test.sh adds ray, so the Ray
# sweep path is tested; the main job does not need it)
EXTRAS=${LATENTNN_EXTRAS:-sim,dev}
CHECK="import latentnn, torch, robosuite, gymnasium_robotics, pytest, rliable"
case ",$EXTRAS," in *,ray,*) CHECK="$CHECK, ray" ;; esac
if ! .venv/bin/python -c "$CHECK" >/dev/null 2>&1 \
   || [ pyproject.toml -nt .venv/.installed ] || [ constraints.txt -nt .venv/.installed ]; then
  echo "setup: installing Python packages into .venv (pinned by constraints.txt)"
  .venv/bin/python -m pip install -q --upgrade pip
  .venv/bin/python -m pip install -q torch==2.13.0
  .venv/bin/python -m pip install -q -c constraints.txt -e ".[$EXTRAS]"
  touch .venv/.installed
fi

# ---- ROS 1 for `latentnn ros-bridge` and tests/test_ros_bridge.py ----------------------
# Debian's ROS 1 Python packages live in /usr/lib/python3/dist-packages, for the system
# python3. The venv sees them through .venv/ros-python, a folder of links to only the ROS
# modules, which a .pth file appends to the venv's sys.path (after its own packages, so
# the venv's numpy, yaml, ... still win). Not the whole dist-packages folder: pip in the
# venv would then count every Debian package there (PyYAML, pyparsing, six, ...) as
# installed and skip it, so .venv would silently depend on apt, and a module missing
# from the venv would be imported from Debian instead of failing. The links carry no
# .egg-info, so pip does not see them at all. A lab with franka_ros sources its catkin
# workspace (PYTHONPATH), which adds franka_msgs etc. the usual way.
ROS_DEBS=(ros-core python3-rospy python3-geometry-msgs python3-sensor-msgs python3-std-msgs)
ROS_MODULES=(rospy rosgraph roslib rospkg catkin catkin_pkg genpy genmsg roscpp rosgraph_msgs
             std_msgs geometry_msgs sensor_msgs)
ROS_DIST=/usr/lib/python3/dist-packages
apt_install "ROS 1 for latentnn ros-bridge" \
  "latentnn ros-bridge and the ros tests need them" "${ROS_DEBS[@]}"
if [ -d "$ROS_DIST/rospy" ]; then
  mkdir -p .venv/ros-python
  for m in "${ROS_MODULES[@]}"; do
    if [ -e "$ROS_DIST/$m" ]; then ln -sfn "$ROS_DIST/$m" ".venv/ros-python/$m"; fi
  done
  # optional for rosgraph (finds this host's addresses when ROS_IP is unset); a compiled
  # module, so it only loads when the venv's python has the system python's version
  for so in "$ROS_DIST"/netifaces.cpython-*.so; do
    if [ -e "$so" ]; then ln -sfn "$so" ".venv/ros-python/$(basename "$so")"; fi
  done
  site=$(.venv/bin/python -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
  echo "$(pwd)/.venv/ros-python" > "$site/latentnn_ros.pth"
  .venv/bin/python -c "import rospy, geometry_msgs.msg, sensor_msgs.msg, std_msgs.msg" \
    || echo "setup: the venv cannot import rospy from $ROS_DIST; latentnn ros-bridge will fail" >&2
fi
echo "setup: ready ($(.venv/bin/python -c 'import torch; print("torch", torch.__version__)'))"
