"""Choosing the render device, and the error when Vulkan is missing."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from sim_bridge.device import INSTALL_HINT, render_device


def test_a_device_is_found_and_cached():
    d = render_device()
    assert d is render_device()
    assert d.is_cpu() or d.is_cuda()


def test_cpu_is_lavapipe():
    assert render_device("cpu").is_cpu()


def test_unknown_preference_is_rejected():
    with pytest.raises(ValueError, match="preference"):
        render_device("tpu")


def test_without_vulkan_the_error_names_the_package_to_install():
    env = dict(os.environ, VK_ICD_FILENAMES="/nonexistent/icd.json", VK_DRIVER_FILES="/nonexistent/icd.json")
    code = (
        "from sim_bridge.device import render_device\n"
        "try:\n    render_device()\nexcept RuntimeError as e:\n    print('ERROR:', e)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert "ERROR:" in out.stdout, out.stderr
    assert "mesa-vulkan-drivers >= 24.3" in out.stdout
    assert INSTALL_HINT in out.stdout
