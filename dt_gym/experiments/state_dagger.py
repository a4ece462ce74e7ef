"""DAgger for a state policy: roll it out, label the states it visits with the expert's chunk, train on the union.

Demos show clean expert paths and DART shows the states the expert's own noise leads to; neither shows where the
*policy's* errors lead (a finger 4 cm above the bar, a drawer stopped half way). :func:`policy_windows` rolls a
:class:`~dt_gym.models.state_policy.StateChunkPolicy` out closed loop, as
:func:`~dt_gym.experiments.state_ceiling.run_state_policy` does (a chunk every ``execute`` steps, the true
privileged state), and cuts every ``label_every``-th visited state into a training window whose targets are the
clean expert's next ``horizon`` actions from that state (the env's state-only labeller, simulated and undone:
:func:`~dt_gym.experiments.relabel.expert_chunk`; 16 simulated steps per label). ``labels="path"`` is the cheap form
(one labeller call per step, no look-ahead): every visited state is labelled with the expert's action there, and a
window's targets are those labels at the next ``horizon`` states of the path the policy took, as DART's "intended"
labels are along the noisy expert's path; a refused state ends the windows that would reach it. ``labels="step"``
keeps only the first of those (the expert's action at the visited state itself, the rest of the chunk masked): the
one label along a policy's path that does not depend on what the policy did next. With ``beta > 0``
each chunk is the expert's with that probability (the first rounds of DAgger's beta schedule), drawn from a
per-episode stream that does not depend on the labels; ``beta = 0`` is the pure policy. A state the labeller
refuses gets no window and is counted by reason.

The windows have :func:`~dt_gym.experiments.state_ceiling.record_windows`' layout, so a round's training set is the
demos + DART windows plus those of every earlier round (``dt-gym exp pixel-modular --control-rounds R``). Their
record says where they came from (``"source": "dagger"``, the round's ``beta``, the policy's own successes).
"""

from __future__ import annotations

import numpy as np

__all__ = ["policy_windows", "LABELS"]


LABELS = ("chunk", "path", "step")


def policy_windows(model, env_id: str, seeds, horizon: int = 16, execute: int = 8, label_every: int = 4,
                   beta: float = 0.0, max_steps: int = 0, progress: bool = False, labels: str = "chunk"
                   ) -> tuple[dict, dict]:
    """Roll ``model`` out from each seed and label what it visits (module docstring).

    Returns ``(record, arrays)`` (a cell store's work): ``record`` ``{kind, source, labels, env_id, beta, episodes,
    policy_successes, expert_chunks, windows, skipped_states}``; ``arrays`` ``inputs (N, D)``, ``targets (N, H,
    A)``, ``mask (N, H)``, ``episode (N,)`` (the seed)."""
    from tqdm.auto import tqdm

    from dt_gym.envs.errors import LabelUnavailable
    from dt_gym.experiments.relabel import expert_chunk, make_labeller
    from dt_gym.experiments.state_ceiling import padded_chunk, state_env, state_input

    if label_every < 1 or not 1 <= execute <= horizon:
        raise ValueError(f"policy_windows: label_every must be >= 1 and execute in [1, {horizon}], got "
                         f"{label_every}, {execute}")
    if not 0.0 <= beta <= 1.0:
        raise ValueError(f"policy_windows: beta must be in [0, 1], got {beta}")
    if labels not in LABELS:
        raise ValueError(f"policy_windows: labels must be one of {LABELS}, got {labels!r}")
    env = state_env(env_id, max_steps)
    inputs, targets, mask, episode = [], [], [], []
    successes, skipped, expert_chunks = [], {}, 0

    def window(row: np.ndarray, chunk: np.ndarray, seed: int) -> None:
        target, valid = padded_chunk(chunk, horizon)
        inputs.append(row), targets.append(target), mask.append(valid), episode.append(seed)

    try:
        for seed in tqdm(list(seeds), desc=f"dagger {env_id.split('/')[-1]} (beta {beta:g})", disable=not progress):
            obs, info = env.reset(seed=int(seed))
            labeller = make_labeller(env)  # made after the reset: it may read the episode's layout
            rng = np.random.default_rng([int(seed), 11])
            queue, t, done, rows, steps = [], 0, False, [], []
            while not done:
                row = state_input(env, obs)
                chunk = None
                if labels in ("path", "step"):
                    rows.append(row)
                    try:
                        steps.append(labeller.label())
                    except LabelUnavailable as e:
                        steps.append(None)
                        skipped[e.reason] = skipped.get(e.reason, 0) + 1
                elif t % label_every == 0:
                    try:
                        chunk = expert_chunk(env, labeller, horizon)[0]
                    except LabelUnavailable as e:
                        skipped[e.reason] = skipped.get(e.reason, 0) + 1
                if chunk is not None:
                    window(row, chunk, int(seed))
                if not queue:
                    expert_turn = rng.random() < beta  # drawn at every replan, label or not
                    if expert_turn and chunk is None:
                        try:
                            chunk = expert_chunk(env, labeller, horizon)[0]
                        except LabelUnavailable:
                            expert_turn = False
                    expert_turn = expert_turn and len(chunk) >= execute
                    expert_chunks += expert_turn
                    run = chunk if expert_turn else model.predict_chunk(row)[0].numpy()
                    queue = list(np.asarray(run[:execute], np.float32))
                obs, _, terminated, truncated, info = env.step(queue.pop(0))
                t += 1
                done = terminated or truncated
            successes.append(bool(info["is_success"]))
            for i in range(0, len(rows), label_every):  # path labels: the next horizon labels along the path
                run = []
                for a in steps[i:i + (horizon if labels == "path" else 1)]:
                    if a is None:
                        break
                    run.append(a)
                if run:
                    window(rows[i], np.stack(run), int(seed))
    finally:
        env.close()
    if not inputs:
        raise RuntimeError(f"policy_windows: no state of {env_id}'s rollouts could be labelled ({skipped})")
    arrays = {"inputs": np.stack(inputs), "targets": np.stack(targets).astype(np.float32),
              "mask": np.stack(mask), "episode": np.asarray(episode, np.int64)}
    return {"kind": "data", "source": "dagger", "labels": labels, "env_id": env_id, "beta": float(beta),
            "episodes": len(successes),
            "policy_successes": int(sum(successes)), "expert_chunks": int(expert_chunks), "windows": len(inputs),
            "skipped_states": skipped}, arrays
