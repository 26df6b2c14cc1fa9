"""A sourced system ROS is kept out of the nodes' environment and this import path."""

from __future__ import annotations

import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from zo_msgs_py import environment

NS = {"d": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}


def _fake_install(root: Path) -> dict[str, str]:
    """What `source /opt/ros/jazzy/setup.bash` would add, for an install at ``root``."""
    site = root / "lib" / "python3.12" / "site-packages"
    (site / "rclpy").mkdir(parents=True)
    (site / "rclpy" / "__init__.py").write_text("raise ImportError('the system rclpy')\n")
    (root / "lib" / "librcl.so").write_bytes(b"")
    return {"PYTHONPATH": f"{site}{os.pathsep}/home/me/tools",
            "LD_LIBRARY_PATH": f"{root / 'lib'}{os.pathsep}/usr/local/cuda/lib64",
            "AMENT_PREFIX_PATH": str(root), "CMAKE_PREFIX_PATH": str(root),
            "ROS_DISTRO": "jazzy"}


def test_clean_drops_exactly_the_other_install(tmp_path: Path) -> None:
    sourced = _fake_install(tmp_path / "ros")
    ours = f"{sys.prefix}/lib/python3/site-packages/ros_rcl.libs"
    env = {**sourced, "LD_LIBRARY_PATH": f"{ours}{os.pathsep}{sourced['LD_LIBRARY_PATH']}",
           "HOME": "/home/me"}
    cleaned, dropped = environment.clean(env)
    assert cleaned["PYTHONPATH"] == "/home/me/tools"
    assert cleaned["LD_LIBRARY_PATH"] == f"{ours}{os.pathsep}/usr/local/cuda/lib64"
    assert "AMENT_PREFIX_PATH" not in cleaned and "ROS_DISTRO" not in cleaned
    assert cleaned["HOME"] == "/home/me"
    assert set(dropped) == {"PYTHONPATH", "LD_LIBRARY_PATH", "AMENT_PREFIX_PATH",
                            "CMAKE_PREFIX_PATH"}
    assert environment.clean({"HOME": "/x"}) == ({"HOME": "/x"}, {})


def test_a_sourced_system_ros_neither_breaks_nor_shadows_this_environment(
        tmp_path: Path) -> None:
    # A fresh shell, as a user's: the wheels' bootstrap has not run in it yet.
    shell = {k: v for k, v in os.environ.items()
             if k not in ("LD_LIBRARY_PATH", "_ROS_WHEELS_BOOTSTRAP_COMPLETE")}
    env = {**shell, **_fake_install(tmp_path / "ros")}
    code = ("import os, zo_field.launch.launcher, rclpy; print(rclpy.__file__); "
            "print(os.environ.get('LD_LIBRARY_PATH', '') + os.environ.get('PYTHONPATH', ''))")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    rclpy_file, paths = out.stdout.splitlines()[-2:]
    assert Path(rclpy_file).resolve().is_relative_to(Path(sys.prefix).resolve())
    assert str(tmp_path) not in paths  # restarted without the other install
    assert "another ROS install is sourced in this shell" in out.stderr
    assert f"LD_LIBRARY_PATH: {tmp_path / 'ros' / 'lib'}" in out.stderr


def test_a_python_path_entry_alone_is_scrubbed_from_sys_path(tmp_path: Path) -> None:
    env = {**os.environ, "PYTHONPATH": _fake_install(tmp_path / "ros")["PYTHONPATH"]}
    code = "import zo_field, rclpy; from zo_msgs_py import environment as e; print(e.SCRUBBED)"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr  # the system rclpy would raise ImportError
    assert str(tmp_path / "ros") in out.stdout
    check = subprocess.run([sys.executable, "-m", "zo_field.launch.launcher", "--check",
                            "--runs-dir", str(tmp_path / "runs")], env=env, capture_output=True,
                           text=True, timeout=120)
    assert check.returncode == 0, check.stderr


def test_the_fastdds_profile_is_given_under_localhost_only(tmp_path: Path) -> None:
    var = environment.FASTDDS_PROFILES_VAR
    local, note = environment.fastdds_profile({"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"})
    assert local[var] == str(environment.FASTDDS_PROFILES) and note is None
    assert environment.fastdds_profile(local) == (local, None)  # given twice: the same
    # Under any other range rmw_fastrtps adds no transport of its own, and the profile's
    # shared memory alone would reach no other host.
    for other in ("SUBNET", "OFF", ""):
        env, note = environment.fastdds_profile({"ROS_AUTOMATIC_DISCOVERY_RANGE": other})
        assert var not in env and note is None
    own = tmp_path / "mine.xml"
    kept, note = environment.fastdds_profile({"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
                                              var: str(own)})
    assert kept[var] == str(own)
    assert note is not None and str(own) in note and str(environment.FASTDDS_PROFILES) in note


def test_the_fastdds_profile_enlarges_the_shared_memory_port() -> None:
    """The packaged file is what its docstring says: the default participant profile,
    whose only user transport is shared memory with a 4096-message port."""
    desc, _ = _transport(environment.FASTDDS_PROFILES)
    assert desc.findtext("d:type", namespaces=NS) == "SHM"
    assert int(desc.findtext("d:port_queue_capacity", namespaces=NS) or 0) == 4096


def test_the_udp_profile_is_given_for_the_udp_transport_and_a_bad_one_is_named() -> None:
    var = environment.FASTDDS_PROFILES_VAR
    local = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    udp, note = environment.fastdds_profile(local, "udp")
    assert udp[var] == str(environment.FASTDDS_UDP_PROFILES) and note is None
    # Either of the project's profiles in the environment is replaced, not kept as "own".
    assert environment.fastdds_profile(udp, "shm") == (
        {**udp, var: str(environment.FASTDDS_PROFILES)}, None)
    assert var not in environment.fastdds_profile({"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"},
                                                  "udp")[0]
    with pytest.raises(ValueError, match="'tcp'"):
        environment.fastdds_profile(local, "tcp")


def _transport(path: Path) -> tuple[ET.Element, ET.Element]:
    """The packaged file's one transport descriptor and default participant profile."""
    root = ET.parse(path).getroot()
    (desc,) = root.findall("d:profiles/d:transport_descriptors/d:transport_descriptor", NS)
    (part,) = root.findall("d:profiles/d:participant", NS)
    assert part.get("is_default_profile") == "true"
    assert [t.text for t in part.findall("d:rtps/d:userTransports/d:transport_id", NS)] == [
        desc.findtext("d:transport_id", namespaces=NS)]
    assert part.findtext("d:rtps/d:useBuiltinTransports", namespaces=NS) == "false"
    return desc, part


def test_the_udp_profile_offers_only_loopback_udp_with_large_buffers() -> None:
    desc, part = _transport(environment.FASTDDS_UDP_PROFILES)
    assert desc.findtext("d:type", namespaces=NS) == "UDPv4"
    for size in ("receiveBufferSize", "sendBufferSize"):
        assert int(desc.findtext(f"d:{size}", namespaces=NS) or 0) == 4 << 20
    locators = part.findall("d:rtps/d:defaultUnicastLocatorList/d:locator/*", NS)
    assert [(loc.tag.split("}")[1], loc.findtext("d:address", namespaces=NS))
            for loc in locators] == [("udpv4", "127.0.0.1")]


def test_the_discovery_server_profile_is_server_0_with_large_buffers() -> None:
    desc, part = _transport(environment.FASTDDS_SERVER_PROFILES)
    assert desc.findtext("d:type", namespaces=NS) == "UDPv4"
    assert int(desc.findtext("d:receiveBufferSize", namespaces=NS) or 0) == 4 << 20
    assert part.findtext("d:rtps/d:builtin/d:discovery_config/d:discoveryProtocol",
                         namespaces=NS) == "SERVER"
    # The GUID prefix Fast DDS gives server id 0 (the first of ROS_DISCOVERY_SERVER).
    assert part.findtext("d:rtps/d:prefix", namespaces=NS) == (
        "44.53.00.5f.45.50.52.4f.53.49.4d.41")
