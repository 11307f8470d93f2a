"""What the paper's model misses in the physics world, step by step, from the TRUE joints.

For each world (hand, object, friction, tendon stiffness; seed ``--seed``) this
twiddles the MuJoCo hand with ``--steps`` random moves (amplitude 0.15 rad) and, per
step that moved, measures against what the estimator sees (the averaged tag pose in the
hand frame, ``handcli.run.online.observation_of``):

- ``take_up``: the tendon the finger took up over the motor's share, dl / (r_m du) per
  finger (1 for an inextensible tendon, eq. 18);
- ``gamma_miss_rad``: largest |Gamma(c_prev, g du) - c_new| over the joints from the
  true previous joints, for g = 1 (the paper) and g = the median take-up of the run (the
  tendon's take-up as one number, ``HandModel.transmission``);
- ``lambda_miss``: eq. 9 from the anchor (the previous observation) through the true
  joints' grasp frames against the observation, position mm and rotation deg, with the
  description's contact points, with the real contacts of the step before (held), and
  with the real contacts before and after (rolling on the fingertip); and the same
  against the noiseless truth (``lambda_miss_noiseless*``: the world's true POM pose at
  the anchor and now), which separates the model's miss from the tag noise;
- ``creep``: eq. 6 over the whole run, from the TRUE joints: the POM's pose now against
  G(c_t) G(c_0)^-1 applied to its pose at the start (both true), mm and deg: how far the
  object has moved in the grasp frame since the start (eq. 6 says it never does; the
  refinement's fixed psi over the whole history pays for it);
- ``chain_drift_rad``: the largest joint error of Gamma chained from the true c_0
  through the run's moves against the true joints, with the described hand, and with the
  median take-up and the real contacts at the start (an oracle hand): what the
  refinement's one c_0 per history pays for Gamma's per-step miss;
- ``fit_cost_at_truth``: the whole-history refinement's cost per residual (its
  whitened pose residuals' mean square, ``refine.FIT_GATE`` the largest it believes)
  with psi from the first observation, at the true joints of every step, and along
  each of the two Gamma chains: whether the model with one c_0 and one psi can explain
  the run at all;
- ``prior_residual_rad``: at the start, the tendon prior's residual of the true joints,
  (r_p th_p + r_d th_d - r_m u_0) / r_d per finger (eq. 16; the prior's band is
  ``filter.tendon_slack``, 0.05 rad): negative where the tendon is stretched at rest.

Medians over the steps are printed; ``--json`` keeps every step.

    python benchmarks/physics_step_model.py [--steps 15] [--seed 1000] [--json [PATH]]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys

import numpy as np
from _results import add_json_option, emit  # benchmarks/_results.py

from handcli.description import load_hand
from handcli.estimation.refine import _pose_rows
from handcli.model.grasp_frame import grasp_frames_of
from handcli.model.motion import gamma
from handcli.model.se3 import inv, rotvec_from_matrix
from handcli.run.config import load_config
from handcli.run.online import observation_of
from handcli.run.worlds import make_world
from handcli.sim.physics.departures import contact_state, step_taking_up

WORLDS = (("model_o", "C", 1.0, 5e4), ("model_o", "C", 1.0, 2e5), ("model_o", "C", 1.0, 5e5),
          ("model_o", "SC", 1.0, 2e5), ("t42", "MC", 1.0, 5e4), ("t42", "MC", 1.0, 2e5),
          ("t42", "MC", 1.0, 5e5), ("model_o", "C", 0.5, 5e5), ("t42", "MC", 0.5, 5e5))


def _miss(h0, h1, c0, c1, anchor, obs) -> tuple[float, float]:
    """eq. 9 from ``anchor`` through G(c1) G(c0)^-1 against ``obs``: (mm, deg)."""
    G0 = grasp_frames_of(h0, c0[None])[0]
    G1 = grasp_frames_of(h1, c1[None])[0]
    pred = G1 @ inv(G0) @ anchor
    return (float(np.linalg.norm(pred[:3, 3] - obs[:3, 3]) * 1e3),
            float(np.degrees(np.linalg.norm(rotvec_from_matrix(obs[:3, :3].T @ pred[:3, :3])))))


def _fit_cost(hand, cs: np.ndarray, seen: list, settings) -> float:
    """The refinement's whitened pose residuals' mean square (``refine._pose_rows``,
    an exact camera) for z_t = G(c_t) psi against the observations ``seen``
    (Observation per row of ``cs`` (T, 2F)), psi from the first."""
    G = grasp_frames_of(hand, cs)
    r = _pose_rows([g[None] for g in G], seen, inv(G[0]) @ seen[0].pose, np.eye(4),
                   settings.sigma_p, settings.sigma_r)
    return float(np.mean(np.square(r)))


def one_world(hand_name: str, obj: str, friction: float, stiffness: float, seed: int,
              steps: int) -> dict:
    cfg = load_config(None)
    w = dataclasses.replace(cfg.world, kind="physics", object=obj)
    w = dataclasses.replace(w, physics=dataclasses.replace(
        w.physics, friction=friction, tendon_stiffness=stiffness))
    hand = load_hand(hand_name)
    world = make_world(hand, w, seed)
    settings = cfg.filter_for(hand)
    cam = np.asarray(world.camera_in_hand, dtype=float)
    rng = np.random.default_rng(seed)
    c_prev = world.truth().copy()
    u0 = np.asarray(world.u0, dtype=float)
    prior_res = (hand.r_p * c_prev[0::2] + hand.r_d * c_prev[1::2] - hand.r_m * u0) / hand.r_d
    tl = world.initial_frames(3)
    anchor = observation_of(tl.frames, cam, settings, "all")
    cs_prev = contact_state(world)
    contacts_first = cs_prev.on_finger[:, :2].copy()
    c_first, true_first = c_prev.copy(), world.pom_in_hand.copy()
    true_anchor = true_first
    seen, seen_c = [anchor], [c_prev.copy()]
    rows = []
    for _ in range(steps):
        du = rng.uniform(-0.15, 0.15, hand.n_fingers)
        tl, take_up = step_taking_up(world, du)
        obs = observation_of(tl.frames, cam, settings, "all")
        c_new = world.truth().copy()
        true_now = world.pom_in_hand.copy()
        cs_new = contact_state(world)
        if obs is None or anchor is None or np.allclose(c_new, c_prev):
            continue
        held = hand.replace(contact_st=cs_prev.on_finger[:, :2].copy())
        after = hand.replace(contact_st=cs_new.on_finger[:, :2].copy())
        rows.append({
            "du": du.tolist(), "c_prev": c_prev.tolist(), "c_new": c_new.tolist(),
            "take_up": take_up.tolist(),
            "tag_move_mm": float(np.linalg.norm(obs.pose[:3, 3] - anchor.pose[:3, 3]) * 1e3),
            "lambda_miss_described": _miss(hand, hand, c_prev, c_new, anchor.pose, obs.pose),
            "lambda_miss_real_held": _miss(held, held, c_prev, c_new, anchor.pose, obs.pose),
            "lambda_miss_real_rolling": _miss(held, after, c_prev, c_new, anchor.pose,
                                              obs.pose),
            "lambda_miss_noiseless_described": _miss(hand, hand, c_prev, c_new, true_anchor,
                                                     true_now),
            "lambda_miss_noiseless_real_held": _miss(held, held, c_prev, c_new,
                                                     true_anchor, true_now),
            "creep": _miss(hand, hand, c_first, c_new, true_first, true_now)})
        anchor, true_anchor, c_prev, cs_prev = obs, true_now, c_new, cs_new
        seen.append(obs)
        seen_c.append(c_new)
    g = float(np.median([r["take_up"] for r in rows])) if rows else 1.0
    for r in rows:
        r["gamma_miss_rad"] = {}
        for key, gain in (("g=1", 1.0), ("g=median take-up", g)):
            cn, failed = gamma(hand, np.array([r["c_prev"]]), gain * np.array([r["du"]]))
            r["gamma_miss_rad"][key] = None if failed[0] else \
                float(np.max(np.abs(cn[0] - np.array(r["c_new"]))))
    oracle = hand.replace(transmission=g, contact_st=contacts_first)
    fit_cost = {"true joints": _fit_cost(hand, np.array(seen_c), seen, settings)}
    for key, h in (("described", hand), ("oracle", oracle)):
        c = c_first[None]
        chain = [c[0]]
        for r in rows:
            c, failed = gamma(h, c, np.array([r["du"]]))
            r.setdefault("chain_drift_rad", {})[key] = None if failed[0] else \
                float(np.max(np.abs(c[0] - np.array(r["c_new"]))))
            if failed[0]:
                break
            chain.append(c[0])
        fit_cost[f"Gamma chain, {key}"] = (_fit_cost(h, np.array(chain), seen, settings)
                                           if len(chain) == len(seen) else None)
    return {"hand": hand_name, "object": obj, "friction": friction, "stiffness": stiffness,
            "seed": seed, "median_take_up": g, "prior_residual_rad": prior_res.tolist(),
            "fit_cost_at_truth": fit_cost, "steps": rows}


def summary(res: dict) -> dict:
    rows = res["steps"]

    def med(f) -> float | None:
        v = [x for x in map(f, rows) if x is not None]
        return float(np.median(v)) if v else None

    def last(key: str) -> float | None:       # the chain's drift at the run's last step
        v = [r["chain_drift_rad"].get(key) for r in rows if "chain_drift_rad" in r]
        return v[-1] if v else None
    return {
        "steps": len(rows), "median_take_up": res["median_take_up"],
        "prior_residual_rad": res["prior_residual_rad"],
        "tag_move_mm": med(lambda r: r["tag_move_mm"]),
        "gamma_miss_g1_rad": med(lambda r: r["gamma_miss_rad"]["g=1"]),
        "gamma_miss_gmed_rad": med(lambda r: r["gamma_miss_rad"]["g=median take-up"]),
        **{f"lambda_{k}_mm_deg": [med(lambda r, k=k, i=i: r[f"lambda_miss_{k}"][i])
                                  for i in (0, 1)]
           for k in ("described", "real_held", "real_rolling", "noiseless_described",
                     "noiseless_real_held")},
        "creep_last_mm_deg": list(rows[-1]["creep"]) if rows else None,
        "chain_drift_last_rad": {k: last(k) for k in ("described", "oracle")},
        "fit_cost_at_truth": res["fit_cost_at_truth"],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=15)
    ap.add_argument("--seed", type=int, default=1000)
    add_json_option(ap, "every world's steps and medians")
    a = ap.parse_args()
    out = []
    for hand_name, obj, mu, k in WORLDS:
        res = one_world(hand_name, obj, mu, k, a.seed, a.steps)
        s = summary(res)
        res["summary"] = s
        out.append(res)
        fmt = lambda v: "n/a" if v is None else f"{v:.3g}"  # noqa: E731
        print(f"{hand_name} {obj} mu {mu:g} k {k:.0e}: {s['steps']} steps, take-up "
              f"{s['median_take_up']:.2f}, prior residual "
              f"{np.round(s['prior_residual_rad'], 2).tolist()} rad, tag move "
              f"{fmt(s['tag_move_mm'])} mm | Gamma miss g=1 {fmt(s['gamma_miss_g1_rad'])}, "
              f"g=take-up {fmt(s['gamma_miss_gmed_rad'])} rad | Lambda from true joints: "
              f"described {fmt(s['lambda_described_mm_deg'][0])} mm "
              f"{fmt(s['lambda_described_mm_deg'][1])} deg, real contacts held "
              f"{fmt(s['lambda_real_held_mm_deg'][0])} mm "
              f"{fmt(s['lambda_real_held_mm_deg'][1])} deg, rolling "
              f"{fmt(s['lambda_real_rolling_mm_deg'][0])} mm "
              f"{fmt(s['lambda_real_rolling_mm_deg'][1])} deg | noiseless: described "
              f"{fmt(s['lambda_noiseless_described_mm_deg'][0])} mm "
              f"{fmt(s['lambda_noiseless_described_mm_deg'][1])} deg, real held "
              f"{fmt(s['lambda_noiseless_real_held_mm_deg'][0])} mm "
              f"{fmt(s['lambda_noiseless_real_held_mm_deg'][1])} deg | creep at the end "
              f"{fmt(s['creep_last_mm_deg'][0])} mm {fmt(s['creep_last_mm_deg'][1])} deg | "
              f"chain drift at the end: described "
              f"{fmt(s['chain_drift_last_rad']['described'])}, oracle "
              f"{fmt(s['chain_drift_last_rad']['oracle'])} rad | fit cost per residual: "
              + ", ".join(f"{k} {fmt(v)}" for k, v in s["fit_cost_at_truth"].items()),
              file=sys.stderr, flush=True)
    emit(a.json, __file__, {"seed": a.seed, "steps": a.steps, "worlds": out})


if __name__ == "__main__":
    main()
