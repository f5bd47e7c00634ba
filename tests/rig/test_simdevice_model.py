"""The simulated rig with the real model behind it, and the `rig sim-device` command.

References: a direct, one-piece simulation of the same model with the same input
(the voltage the simulated supply applied, from ``SimRig.voltage_profile``).
"""
from __future__ import annotations

import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from model.integrate import simulate
from model.params import paper_params
from rig.config import EncoderAxis, EncoderConfig, SupplyConfig, load_rig_config
from rig.devices import EncoderDevice, Supply
from rig.protocol import Frames
from rig.simdevice import ModelPlant, SimRig
from conftest import ctrl_c_as_at_a_terminal, exit_after_ctrl_c

REPO = Path(__file__).resolve().parents[2]
AXIS = EncoderAxis(4000)


def test_model_plant_block_by_block_is_one_simulation():
    params = paper_params()
    plant = ModelPlant(params)
    rate = 3124.0
    k = np.arange(1, 3 * 3124 + 1)
    theta, phi = [], []
    for block in np.array_split(k, 300):  # 10 ms blocks, -9 V from the start
        th, ph = plant.advance(block / rate, -9.0)
        theta.append(th)
        phi.append(ph)
    ref = simulate(params, u=-9.0, t_span=(0.0, k[-1] / rate), rate_hz=rate, sections=False)
    assert np.allclose(ref.t[1:], k / rate, atol=1e-12, rtol=0)
    # restarting the integrator every block changes its steps, not the solution
    assert np.max(np.abs(np.concatenate(theta) - ref.theta[1:])) < 1e-5
    assert np.max(np.abs(np.concatenate(phi) - ref.phi[1:])) < 1e-5


def test_streamed_angles_match_a_direct_simulation_to_the_encoder_resolution():
    params = paper_params()
    with SimRig(ModelPlant(params), theta_axis=AXIS, phi_axis=AXIS, speed=2.0) as sim:
        with EncoderDevice(EncoderConfig(sim.encoder_path, theta=AXIS, phi=AXIS)) as enc, Supply(
            SupplyConfig(sim.supply_path, u_min_V=-12.0, u_max_V=12.0, slew_V_per_s=100.0)
        ) as sup:
            sup.set_voltage(-9.0)
            sup.set_output(True)
            enc.start()
            time.sleep(1.0)  # 2 s of device time
            enc.stop()
            sup.safe_off()
            chunks = []
            while (c := enc.read_chunk(timeout_s=0)) is not None:
                chunks.append(c)
        profile = sim.voltage_profile()
    f = Frames.concat([c.frames for c in chunks])
    assert f.counts.lost_frames == 0 and len(f) > 5000
    t_dev = sim.sample_time_s(f.ticks)
    ref = simulate(params, u=profile, t_span=(0.0, t_dev[-1] + 0.01), rate_hz=3124.0, sections=False)
    theta_ref = np.interp(t_dev, ref.t, ref.theta)
    phi_ref = np.interp(t_dev, ref.t, ref.phi)
    # one count (an incremental counter), plus the tick rounding (0.5 us at < 12 rad/s)
    # and the linear interpolation of the reference between its samples
    tol = AXIS.resolution_rad + 1e-4
    assert np.max(np.abs(AXIS.to_rad(f.theta_counts) - theta_ref)) < tol
    assert np.max(np.abs(AXIS.to_rad(f.phi_counts) - phi_ref)) < tol
    assert np.ptp(AXIS.to_rad(f.theta_counts)) > 5  # the crank turned: the voltage arrived


def test_rig_sim_device_command():
    cmd = [sys.executable, "-X", "faulthandler", "-m", "rig.cli", "sim-device", "--speed", "1", "--config", str(REPO / "rig" / "rig.toml")]
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=ctrl_c_as_at_a_terminal)
    try:
        enc_line, sup_line = proc.stdout.readline(), proc.stdout.readline()
        assert enc_line.startswith("encoder: /dev/") and sup_line.startswith("supply:  /dev/")
        cfg = load_rig_config(REPO / "rig" / "rig.toml")
        with EncoderDevice(replace(cfg.encoder, port=enc_line.split()[1])) as enc:
            assert enc.info.rate_hz == cfg.encoder.rate_hz
            enc.start()
            time.sleep(0.3)
            enc.stop()
            assert enc.read_chunk(timeout_s=0.5) is not None
        with Supply(replace(cfg.supply, port=sup_line.split()[1])) as sup:
            assert sup.identity.startswith("PendulumRig,Supply-sim")
        exit_after_ctrl_c(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_rig_sim_device_names_a_bad_params_file(tmp_path):
    bad = tmp_path / "p.toml"
    bad.write_text("this is not toml = = =")
    r = subprocess.run([sys.executable, "-m", "rig.cli", "sim-device", "--params", str(bad)], cwd=REPO,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and str(bad) in r.stderr and "Traceback" not in r.stderr
