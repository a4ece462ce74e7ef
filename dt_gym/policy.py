"""``DreamTrajectoryPolicy``: the user-facing policy object (LeRobot contract + stable-baselines3 ``predict``).

* ``reset()``, ``predict_chunk(obs) -> (actions (B, H, A), trajectory (B, H, 7) | None)``,
  ``predict_action_chunk(obs) -> (B, H, A)`` and ``select_action(obs)`` with a per-env chunk queue that replans
  every ``execute`` steps (LeRobot's ``select_action`` idiom); ``needs_replan(i)`` / ``drop_queued_actions()``
  expose the queue.
* ``predict(observation, state=None, episode_start=None, deterministic=False) -> (actions, state)``: the
  stable-baselines3 ``PolicyPredictor`` protocol, batched (``(n_envs, ...)``) or unbatched, clearing env ``i``'s
  queue where ``episode_start[i]``, so ``evaluate_policy`` runs it on a ``VecEnv`` unchanged.
* ``from_bundle(bundle, variant)`` builds one of the paper's ablation variants from a checkpoint bundle.

Variants (:data:`VARIANTS`, :attr:`DreamTrajectoryPolicy.variant`):

* ``"action_only"`` - a checkpoint trained with ``trajectory_guidance=False`` (pi0.5-style baseline);
* ``"traj"`` - the trajectory-guided policy, executing its proposed chunk ("DT w/o refiner");
* ``"dt"`` - trajectory-guided + world-model refinement of every chunk (full DreamTrajectory);
* ``"random"`` / ``"oracle"`` - the refiner's controls: a random candidate, or candidates scored by true simulator
  rollouts (needs ``oracle=``).

Everything runs on :attr:`DreamTrajectoryPolicy.device` (the model's unless given); observations are converted
to tensors once per call and actions back to numpy once, at the Gymnasium border. Camera images of another
resolution than the checkpoint's are resized with area interpolation (:func:`dt_gym.models.encoders.resize_images`),
so a model trained on 64x64 frames runs on a 96x96 env. Sampled actions are clipped to ``[-1, 1]`` (the policy's
own output, like SB3's ``predict``).

Randomness is per episode (:mod:`dt_gym.seeding`): each replan of env ``i`` draws its flow-matching noise (and the
refiner's candidates) from generators seeded by ``(seed, episode seed, replan index)``, where the episode seed is
the one given to ``reset(i, seed=...)`` (``reset(seed=s)``: env ``i`` gets ``s + i``, as gymnasium's vector envs
seed their sub-envs). So an episode draws the same noise alone or in a vector env of any size, in any order.
``deterministic`` draws the same noise at every call (a generator seeded with ``seed``: flow matching has no mean
action).
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import torch

from dt_gym.bundle import CheckpointBundle, read_bundle, resolve_bundle
from dt_gym.instructions import INSTRUCTION_KEY, decode_instruction
from dt_gym.models.encoders import resize_images
from dt_gym.models.precision import resolve_precision
from dt_gym.refine import RefinerConfig, TrajectoryRefiner
from dt_gym.refine.context import RefinementContext, batch_observation
from dt_gym.refine.presets import named_config
from dt_gym.refine.refiner import RefineResult, attach_reference, attach_verifier
from dt_gym.refine.sampler import PolicyChunkSampler
from dt_gym.variants import POLICY_COMPONENTS, VARIANTS, variant_refiner

__all__ = ["DreamTrajectoryPolicy", "VARIANTS"]

class DreamTrajectoryPolicy:
    """A trajectory-guided (or action-only) flow-matching policy, optionally refined by a world model.

    Args:
        model: a :class:`dt_gym.models.policy_model.TrajectoryGuidedPolicyModel`.
        world_model: a trajectory world model (``encode``/``rollout``) for the ``dt`` variant, or ``None``.
        refiner: refinement settings (used when ``world_model`` is given or for the oracle/random baselines).
        execute: actions executed from each chunk before replanning (``1 <= execute <= H``).
        instruction: default language instruction (str, or one per env). An observation's ``"instruction"``
            entry (:class:`dt_gym.wrappers.InstructionObservation`) overrides it, an ``instruction=`` argument of
            ``predict`` / ``predict_chunk`` overrides both.
        num_inference_steps: Euler steps ``K`` (default: the model's config).
        seed: seed of the sampling generator.
        oracle: for ``RefinerConfig(selection="oracle")``: the env (or one env per env index, e.g. a
            ``SyncVectorEnv``'s ``envs``) whose simulator replays the candidates, or a callable ``(env_index,
            candidates (N, H, A)) -> (N, H, 7)``; see :func:`dt_gym.refine.oracle.bind_oracle`. :meth:`set_oracle`
            binds one later.
        device: where sampling and refinement run; the model (and world model) are moved there. Default: the
            model's device.
        batch_inference: envs that replan at the same step share ONE batched policy + refiner call (fast, the
            default). ``False`` plans them one row at a time: each env's chunk is then bit-identical to running
            that env alone, whatever ran beside it (batched matmuls may round differently from unbatched ones,
            which can change an episode's outcome); ``dt-gym eval`` uses it unless ``--batch-inference``.

    Example:
        >>> # policy = DreamTrajectoryPolicy.from_bundle(variant="dt")   # the shipped checkpoints
        >>> # action, _ = policy.predict(obs)   # SB3-style; or policy.select_action(obs)
    """

    def __init__(self, model, world_model=None, refiner: RefinerConfig | None = None, execute: int = 8,
                 instruction: str | Sequence[str] | None = None, num_inference_steps: int | None = None,
                 seed: int = 0, oracle=None, device: str | torch.device | None = None,
                 batch_inference: bool = True):
        self.device = torch.device(device) if device is not None else model.device
        if model.device != self.device:
            model = model.to(self.device)
        self.model = model.eval()
        self.config = model.config
        self.embodiment = model.embodiment
        H = self.config.horizon
        if not 1 <= execute <= H:
            raise ValueError(f"DreamTrajectoryPolicy: execute must be in [1, {H}], got {execute}")
        self.execute = execute
        if world_model is not None:
            wm_emb = getattr(world_model, "embodiment", None)
            if wm_emb is not None:
                self.embodiment.check_same(wm_emb, what="world model")
            wm_h = getattr(getattr(world_model, "config", None), "horizon", H)
            if wm_h != H:
                raise ValueError(f"world model horizon {wm_h} != policy horizon {H}")
            if isinstance(world_model, torch.nn.Module) and world_model.device != self.device:
                world_model = world_model.to(self.device).eval()
        self.world_model = world_model
        self.refiner_config = refiner or RefinerConfig(selection="world_model" if world_model else "original")
        if self.refiner_config.selection in ("world_model", "oracle") and not self.config.trajectory_guidance:
            raise ValueError("refinement against a planned trajectory needs a trajectory-guided checkpoint; this one "
                             "was trained with trajectory_guidance=False")
        if self.refiner_config.selection == "world_model" and world_model is None:
            raise ValueError("RefinerConfig(selection='world_model') needs world_model=...")
        self.refiner = TrajectoryRefiner(world_model, self.refiner_config, device=self.device)
        self.context = RefinementContext(self.refiner, self.embodiment.image_keys, self.embodiment.action_dim,
                                         oracle=oracle)
        self._obs_keys = (*self.embodiment.image_keys, "state")
        self.instruction = instruction
        self.num_inference_steps = num_inference_steps
        self.seed = seed
        self.batch_inference = bool(batch_inference)
        self.generator = torch.Generator(device=self.device).manual_seed(seed)
        self._queues: dict[int, deque] = {}
        self.last_timing: dict[str, float] = {}
        self.last_plan: dict[int, dict] = {}  # env index -> {"actions": (H, A), "trajectory": (H, 7) | None}
        self.last_replanned: tuple[int, ...] = ()  # env indices that replanned in the latest predict()
        self.last_refine = None  # the latest RefineResult (tensors on self.device), None without refinement
        self.last_diagnostics: dict | None = None  # its numpy diagnostics (dt_gym.refine.refiner.DIAGNOSTIC_KEYS)
        self.variant_name: str | None = None  # set by from_bundle

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_pretrained(cls, policy_dir: str | Path, world_model_dir: str | Path | None = None,
                        refiner: RefinerConfig | None = None, **kwargs) -> DreamTrajectoryPolicy:
        """Load a policy checkpoint (and a world-model checkpoint for the ``dt`` variant)."""
        from dt_gym.models.policy_model import TrajectoryGuidedPolicyModel

        model = TrajectoryGuidedPolicyModel.from_pretrained(policy_dir)
        wm = None
        if world_model_dir is not None:
            from dt_gym.models.world_models import load_world_model

            wm = load_world_model(world_model_dir, embodiment=model.embodiment).eval()
        return cls(model, wm, refiner, **kwargs)

    @classmethod
    def from_bundle(cls, bundle: str | Path | CheckpointBundle | None = None, variant: str | None = None,
                    refiner: RefinerConfig | str | None = None, seed: int = 0, policy: str | None = None,
                    reference=None, **kwargs) -> DreamTrajectoryPolicy:
        """A policy from a checkpoint bundle (default: the shipped one), in one of two ways:

        * ``variant`` (:data:`dt_gym.variants.VARIANTS`, default ``"dt"``): a named setting; ``refiner`` is the
          base refinement (default ``RefinerConfig(seed=seed)``) each variant derives its own from (``traj``:
          none, ``dt_paper``: the paper's rule, ``score_consensus``: the base's candidates scored by consensus
          alone, ...);
        * ``policy="traj" | "action_only"`` with ``refiner`` a :class:`RefinerConfig` or a name of
          :data:`dt_gym.refine.presets.NAMED_CONFIGS`: that exact configuration, unchanged.

        ``reference``: a reference policy (``obs -> (B, H, A)`` chunks, e.g.
        ``ModularCameraPolicy.from_pretrained(task=...).as_reference()``) for a refiner that scores agreement with
        one (``w_reference > 0``; :func:`~dt_gym.refine.refiner.attach_reference`). Other keyword arguments go to
        the constructor (``execute``, ``oracle``, ``device``...).
        """
        if policy is not None:
            if variant is not None:
                raise ValueError("from_bundle: give variant= (a named setting) or policy= with refiner= (an exact "
                                 "configuration), not both")
            if policy not in POLICY_COMPONENTS:
                raise ValueError(f"unknown policy {policy!r}; choose from {tuple(POLICY_COMPONENTS)}")
            if refiner is None:
                raise ValueError("from_bundle(policy=...) runs the refiner configuration given: pass refiner= (a "
                                 "RefinerConfig or a configuration name)")
            component, rc, name = POLICY_COMPONENTS[policy], refiner, None
            if isinstance(rc, str):
                rc, name = named_config(rc, seed), rc
        else:
            variant = variant or "dt"
            if isinstance(refiner, str):
                raise ValueError("from_bundle: a refiner configuration name needs policy= (it runs as named); a "
                                 "variant takes a base RefinerConfig")
            rc = variant_refiner(variant, refiner or RefinerConfig(seed=seed))
            component, name = VARIANTS[variant].component, variant
        if not isinstance(rc, RefinerConfig):
            raise TypeError(f"from_bundle: refiner must be a RefinerConfig or a configuration name, got "
                            f"{type(rc).__name__}")
        if bundle is None or not isinstance(bundle, CheckpointBundle):
            bundle = resolve_bundle() if bundle is None else read_bundle(bundle) or CheckpointBundle(Path(bundle))
        what = f"variant {name!r}" if name else f"policy {policy!r} with {rc.selection} selection"
        needs_wm = rc.selection == "world_model"
        wm_dir = bundle.require("world_model", what) if needs_wm else None
        out = cls.from_pretrained(bundle.require(component, what), wm_dir, refiner=rc, seed=seed, **kwargs)
        if rc.w_verifier > 0:  # the same-state verifier scores with the world model's features
            from dt_gym.models.world_models.verifier import load_verifier

            attach_verifier(out.world_model, load_verifier(bundle.require("verifier", what), wm_dir))
        if rc.w_reference > 0 and reference is None:
            raise ValueError(f"{what} scores agreement with a reference policy (w_reference = {rc.w_reference}): "
                             f"pass reference= (e.g. ModularCameraPolicy.from_pretrained(task=...).as_reference())")
        attach_reference(out.refiner, reference)
        out.variant_name = variant if policy is None else None
        return out

    @property
    def variant(self) -> str:
        """The :data:`VARIANTS` name this policy was built as (``from_bundle``), else the one its setup matches."""
        if self.variant_name is not None:
            return self.variant_name
        if not self.config.trajectory_guidance:
            return "action_only"
        return "traj" if self.refiner_config.selection == "original" else (
            "dt" if self.refiner_config.selection == "world_model" else self.refiner_config.selection)

    def set_oracle(self, oracle) -> None:
        """Bind the simulator(s) the ``oracle`` selection replays candidates in (see the ``oracle`` argument)."""
        self.context.set_oracle(oracle)

    # ------------------------------------------------------------------ LeRobot contract
    def reset(self, env_index: int | None = None, seed: int | None = None) -> None:
        """Start new episodes (all envs, or env ``env_index``): forget queued actions and the previous action. Call
        on ``env.reset()``.

        ``seed`` is the episode's seed, the one the env was reset with: every random draw of the episode derives
        from it and the replan index (for all envs, env ``i`` gets ``seed + i``), so a run is reproducible
        whatever ran before or beside it. Without it, an env's episode seed derives from its index and episode
        count (still repeatable for the same sequence of calls).
        """
        self.drop_queued_actions(env_index)
        self.context.reset(env_index, seed)
        if seed is not None and env_index is None:
            self.generator.manual_seed(seed)  # bind_sampler's running generator
            self.refiner.reset(seed)

    def drop_queued_actions(self, env_index: int | None = None) -> None:
        """Discard the queued actions (all envs, or one), so the next call replans at once (LeRobot's
        ``drop_queued_actions``)."""
        if env_index is None:
            self._queues.clear()
        else:
            self._queues.pop(env_index, None)

    def needs_replan(self, env_index: int) -> bool:
        """Whether env ``env_index``'s queue is empty, i.e. its next ``predict`` samples a new chunk."""
        return not self._queues.get(env_index)

    def _instructions(self, B: int, instruction, obs: Mapping | None = None) -> list[str]:
        """One instruction per row: the ``instruction`` argument, else the observation's ``"instruction"`` entry
        (:class:`dt_gym.wrappers.InstructionObservation`), else the policy's default."""
        text = instruction
        if text is None and obs is not None and INSTRUCTION_KEY in obs:
            text = decode_instruction(obs[INSTRUCTION_KEY])
        if text is None:
            text = self.instruction
        if text is None:
            raise ValueError("DreamTrajectoryPolicy: no instruction; pass instruction=... (e.g. info['instruction']) "
                             "or wrap the env with dt_gym.wrappers.InstructionObservation")
        texts = [text] * B if isinstance(text, str) else list(text)
        if len(texts) != B:
            raise ValueError(f"DreamTrajectoryPolicy: {len(texts)} instructions for a batch of {B}")
        return texts

    def _tensors(self, obs: Mapping) -> tuple[dict[str, torch.Tensor], bool]:
        """The observation entries the policy reads as ``(B, ...)`` tensors on :attr:`device` (one conversion)."""
        if not isinstance(obs, Mapping):
            raise TypeError(f"DreamTrajectoryPolicy: observation must be a dict, got {type(obs).__name__}")
        if "state" not in obs:
            raise ValueError(f"DreamTrajectoryPolicy: observation is missing ['state'] (has {sorted(obs)})")
        batched = np.ndim(obs["state"]) == 2
        try:
            return batch_observation(obs, self._obs_keys, batched, self.device), batched
        except ValueError as e:
            raise ValueError(f"DreamTrajectoryPolicy: {e}") from None

    def _model_batch(self, obs: dict[str, torch.Tensor], texts: list[str]) -> dict:
        views = self.embodiment.image_keys
        batch = {k: resize_images(v, self.config.image_size) if k in views else v for k, v in obs.items()}
        batch["instruction"] = texts
        return batch

    def _sampler(self, batch: dict, generator: torch.Generator, prefix=None) -> PolicyChunkSampler:
        steps = self.refiner_config.sample_steps or self.num_inference_steps
        precision = resolve_precision(self.refiner_config.sample_precision, self.device)
        return PolicyChunkSampler(self.model, batch, generator, steps, precision, prefix)

    def bind_sampler(self, obs: dict, instruction=None, generators=None) -> PolicyChunkSampler:
        """This policy as a :class:`~dt_gym.refine.sampler.ChunkSampler` for observation(s) ``obs``: more samples
        of its chunks (``sample(n)``) or re-samples near given ones (``renoise``), e.g. for diagnostics that
        compare scorers on one candidate set. ``generators``: one per observation row (default: the policy's
        running generator)."""
        tensors, _ = self._tensors(obs)
        texts = self._instructions(tensors["state"].shape[0], instruction, obs)
        return self._sampler(self._model_batch(tensors, texts), self.generator if generators is None else generators)

    def _plan(self, obs: dict[str, torch.Tensor], texts: list[str], deterministic: bool,
              env_indices: Sequence[int]) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Sample and refine chunks for a batch: in one call, or row by row (``batch_inference=False``)."""
        idx = list(env_indices)
        if self.batch_inference or len(idx) <= 1:
            return self._plan_batch(obs, texts, deterministic, idx)
        outs, results, diags, timings = [], [], [], []
        for k, i in enumerate(idx):
            row = {key: v[k:k + 1] for key, v in obs.items()}
            outs.append(self._plan_batch(row, texts[k:k + 1], deterministic, [i]))
            results.append(self.last_refine)
            diags.append(self.last_diagnostics)
            timings.append(self.last_timing)
        self.last_timing = {key: sum(t[key] for t in timings) for key in timings[0]}
        if results[0] is not None:
            self.last_refine = RefineResult.concat(results)
            self.last_diagnostics = self.last_refine.diagnostics(
                plan=None if outs[0][1] is None else torch.cat([o[1] for o in outs]),
                proposal=torch.as_tensor(np.concatenate([d["proposal"] for d in diags])))
        traj = None if outs[0][1] is None else torch.cat([o[1] for o in outs])
        return torch.cat([o[0] for o in outs]), traj

    @torch.no_grad()
    def _plan_batch(self, obs: dict[str, torch.Tensor], texts: list[str], deterministic: bool,
                    env_indices: Sequence[int]) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Sample and refine chunks for a batch of tensors: ``(actions (B, H, A), plan (B, H, 7) | None)``.

        Row ``k`` draws from env ``env_indices[k]``'s own stream for this replan (then counts the replan)."""
        if deterministic:
            gen = [torch.Generator(device=self.device).manual_seed(self.seed) for _ in env_indices]
        else:
            gen = self.context.generators(env_indices, self.seed, "policy")
        t0 = time.perf_counter()
        batch = self._model_batch(obs, texts)
        prefix = self.model.encode_observation(batch)  # shared by the proposal and the refiner's extra samples
        actions, traj = self.model.sample(batch, num_steps=self.num_inference_steps, generator=gen, prefix=prefix)
        actions = actions.clamp(-1.0, 1.0)
        timing = {"policy_ms": 1e3 * (time.perf_counter() - t0), "world_model_ms": 0.0, "refiner_ms": 0.0}
        self.last_refine = self.last_diagnostics = None
        if self.refiner_config.selection != "original":
            proposal = actions
            sampler = self._sampler(batch, gen, prefix) if self.refiner_config.needs_sampler else None
            res = self.context.refine(self.context.model_observation(obs), actions, traj, env_indices, sampler)
            actions = res.actions
            self.last_refine = res
            self.last_diagnostics = res.diagnostics(plan=traj, proposal=proposal)
            # the oracle "predicts" by replaying every candidate in the simulator: not world-model time
            predictor = "oracle_replay_ms" if self.refiner_config.selection == "oracle" else "world_model_ms"
            timing[predictor] = res.timing_ms["predict"]
            timing["refiner_ms"] = res.timing_ms["total"] - res.timing_ms["predict"]
        self.context.advance(env_indices)
        self.last_timing = timing
        return actions, traj

    def predict_chunk(self, obs: dict, instruction=None, deterministic: bool = False,
                      env_indices: Sequence[int] | None = None):
        """Sample (and refine) chunks: ``(actions (B, H, A), trajectory (B, H, 7) | None)`` as numpy.

        Unbatched observations give unbatched outputs. ``env_indices`` say which env each row belongs to (the
        previous action joined by ``S_smooth``, the oracle's simulator); default ``0 .. B - 1``.
        """
        tensors, batched = self._tensors(obs)
        B = tensors["state"].shape[0]
        idx = list(range(B)) if env_indices is None else list(env_indices)
        actions, traj = self._plan(tensors, self._instructions(B, instruction, obs), deterministic, idx)
        a = actions.cpu().numpy()
        tr = None if traj is None else traj.cpu().numpy()
        if not batched:
            return a[0], None if tr is None else tr[0]
        return a, tr

    def predict_action_chunk(self, obs: dict, instruction=None) -> np.ndarray:
        """LeRobot-compatible: only the (refined) action chunk."""
        return self.predict_chunk(obs, instruction)[0]

    def select_action(self, obs: dict, instruction=None) -> np.ndarray:
        """Next action ``(A,)`` (or ``(B, A)``), replanning when the queue is empty (every ``execute`` steps)."""
        actions, _ = self.predict(obs, instruction=instruction)
        return actions

    # ------------------------------------------------------------------ stable-baselines3 protocol
    def predict(self, observation: dict, state=None, episode_start=None, deterministic: bool = False,
                instruction=None):
        """SB3 ``predict``: ``(n_envs, A)`` actions for a batched observation, ``(A,)`` for an unbatched one.

        Envs whose queue is empty replan together in ONE batched policy (and refiner) call; which ones did is in
        :attr:`last_replanned`. ``state`` is passed through unchanged (the queues live in the policy, keyed by env
        index).
        """
        tensors, batched = self._tensors(observation)
        n = tensors["state"].shape[0]
        if episode_start is not None:
            for i, start in enumerate(np.asarray(episode_start, dtype=bool).reshape(-1)):
                if start:
                    self.reset(i)
        need = [i for i in range(n) if self.needs_replan(i)]
        texts = self._instructions(n, instruction, observation)
        self.last_plan = {}
        self.last_replanned = tuple(need)
        if need:
            rows = torch.as_tensor(need, device=self.device)
            sub = {k: v.index_select(0, rows) for k, v in tensors.items()}
            actions, trajs = self._plan(sub, [texts[i] for i in need], deterministic, need)
            chunks = actions.cpu().numpy()
            trajs = None if trajs is None else trajs.cpu().numpy()
            for k, i in enumerate(need):
                self._queues[i] = deque(chunks[k, :self.execute])
                self.last_plan[i] = {"actions": chunks[k], "trajectory": None if trajs is None else trajs[k]}
            self.context.record_chunk(need, chunks, self.execute)  # what the next chunk should cohere with
        out = np.stack([self._queues[i].popleft() for i in range(n)]).astype(np.float32)
        self.context.record_executed(range(n), out)
        return (out if batched else out[0]), state
