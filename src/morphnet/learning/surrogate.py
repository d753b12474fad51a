"""Fast morphology prediction with a trained surrogate.

>>> from morphnet import Surrogate
>>> sur = Surrogate.load("surrogate.pt", scene="mag3_planar")     # refuses another scene's checkpoint
>>> pred = sur.predict(u)                                        # u: (B, n_u) raw actuations (SI)
>>> pred.classes["initial"], pred.names["initial"], pred.probabilities["initial"]
>>> pred.in_domain                                               # (B,) False: outside the training data
>>> pred = sur.predict(u, fallback="exact", error_rate=1e-4)     # low confidence → exact solve + label
>>> pred.fallback                                                # (B,) True: labels from the exact solver

Non-finite actuations are refused (a ``ValueError`` naming the sample and the column). Actuations outside
the training domain (:attr:`Surrogate.domain`: the range of the training actuations, recorded in the
checkpoint) are predicted but flagged per sample in :attr:`Prediction.in_domain`: such a prediction is an
extrapolation.

**Prediction that never guesses silently.** With ``fallback="exact"`` and ``error_rate=δ`` the samples
whose calibrated confidence is below the split-conformal threshold (:mod:`morphnet.learning.calibration`),
and every sample outside the training domain, are solved and labelled exactly (the checkpoint's scene,
solver and labeller settings); for fresh samples like the calibration ones the probability that a returned
label is not exact is at most ``δ`` (on average over calibration sets; with ``confidence=1 − α`` the true
rate exceeds ``δ`` with probability at most ``α``), and ``δ = 0`` solves every sample. A checkpoint
without a calibration (written before calibrations were stored, or trained without held-out test data)
refuses ``δ > 0`` with an error saying how to calibrate it; ``δ = 0`` needs none.

**Identity is physics.** A checkpoint records the physics identity of its training data
(:mod:`morphnet.morphology.identity`: scene, solver and labeller, with their hashes). ``Surrogate.load(...,
scene=...)``, :meth:`Surrogate.exact` with a scene and :meth:`Surrogate.check_data` refuse another robot,
magnets, loads, discretisation (:meth:`Surrogate.check_data`: also solver or labeller) with a
:class:`SceneMismatchError` naming the first differing field (``scene.robot.youngs_modulus: 1000000 in the
checkpoint, 2000000 here``); ``allow_mismatch=True`` accepts it for a deliberate transfer study, and the
note is kept in :attr:`Surrogate.notes`. A checkpoint written before identities were recorded is compared
through the scene config it records (said in the note), or by its actuation names only.

Checkpoints are read with ``torch.load(weights_only=True)`` (see :mod:`morphnet.learning.checkpoint`): a
file holding pickled Python objects is refused, nothing in it is executed. Both the exported
``surrogate.pt`` and the Lightning ``.ckpt`` written by ``morphnet-train`` load. Needs torch only (no
Lightning).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch import Tensor

from morphnet.learning.calibration import Calibration, logit_margins
from morphnet.learning.checkpoint import CheckpointError, read_checkpoint_tensors, write_checkpoint
from morphnet.learning.domain import Domain
from morphnet.learning.net import MorphNet
from morphnet.physics.identity import ACCEPTED, PhysicsMismatchError
from morphnet.physics.scene import Scene, require_finite

if TYPE_CHECKING:
    from morphnet.morphology.identity import Recorded
    from morphnet.morphology.morse import MorseResult
    from morphnet.physics.equilibrium import Equilibrium

__all__ = ["Prediction", "SceneMismatchError", "Surrogate"]


class SceneMismatchError(PhysicsMismatchError):
    """A surrogate was requested for a scene (or data) of other physics than its training data: another
    actuation layout, robot, magnets, loads, discretisation — or, for data, solver or labeller."""


@dataclass
class Prediction:
    """Batched surrogate output.

    Attributes:
        classes: ``{strategy: (B,) long}`` predicted Morse counts (class indices).
        probabilities: ``{strategy: (B, C) float32}`` class probabilities (softmax).
        class_names: ``{strategy: [name of class 0, 1, …]}``.
        regression: ``(B, *shape)`` regression output in physical units (None without a regression head).
        regression_name: the regression target (``projections_initial``, ``theta``) or None.
        in_domain: ``(B,) bool``: the actuation lies in the surrogate's training domain (False: the
            prediction is an extrapolation); None where unknown.
        fallback: ``(B,) bool``: the sample's labels come from the exact solver (``predict(...,
            fallback="exact")``: low confidence or outside the domain; their probabilities are one-hot);
            None without fallback.
    """

    classes: dict[str, Tensor]
    probabilities: dict[str, Tensor]
    class_names: dict[str, list[str]]
    regression: Tensor | None = None
    regression_name: str | None = None
    in_domain: Tensor | None = None
    fallback: Tensor | None = None
    _names: dict[str, np.ndarray] = field(default_factory=dict, repr=False)

    @property
    def strategies(self) -> list[str]:
        return list(self.classes)

    @property
    def names(self) -> dict[str, np.ndarray]:
        """``{strategy: (B,) str array}`` class names of the predictions."""
        from morphnet.morphology.morse import class_name

        for s, c in self.classes.items():
            if s not in self._names:
                table = list(self.class_names[s])
                counts = c.cpu().numpy()
                if counts.size and int(counts.max()) >= len(
                    table
                ):  # an exact count beyond the head's classes
                    table += [class_name(k, s) for k in range(len(table), int(counts.max()) + 1)]
                self._names[s] = np.asarray(table)[counts]
        return dict(self._names)

    def confidence(self, strategy: str) -> Tensor:
        """``(B,)`` probability of the predicted class."""
        return self.probabilities[strategy].max(dim=1).values

    def __len__(self) -> int:
        return len(next(iter(self.classes.values())))

    def numpy(self) -> dict[str, np.ndarray]:
        """Flat dict of numpy arrays: ``<s>`` (class), ``<s>_name``, ``<s>_prob`` (B, C), ``regression``,
        ``in_domain``, ``fallback``."""
        out: dict[str, np.ndarray] = {}
        for s in self.classes:
            out[s] = self.classes[s].cpu().numpy()
            out[f"{s}_name"] = self.names[s]
            out[f"{s}_prob"] = self.probabilities[s].cpu().numpy()
        if self.regression is not None:
            out["regression"] = self.regression.cpu().numpy()
        if self.in_domain is not None:
            out["in_domain"] = self.in_domain.cpu().numpy()
        if self.fallback is not None:
            out["fallback"] = self.fallback.cpu().numpy()
        return out


def _as_scene(scene: Any) -> Scene:
    """A Scene from a Scene, a shipped scene's name or a scene mapping."""
    return scene if isinstance(scene, Scene) else Scene.from_config(scene)


class Surrogate:
    """A trained surrogate network with its metadata, ready to predict.

    Args:
        net: the network (normalisation inside).
        metadata: surrogate metadata (``spec``, ``scene``, ``actuation_names``, ``strategies``,
            ``class_names``, …; see :mod:`morphnet.learning.checkpoint`).
        device: where to run.
        calibration: the split-conformal calibration (:meth:`calibrate`), if any.
    """

    def __init__(
        self,
        net: MorphNet,
        metadata: Mapping[str, Any],
        device: str | torch.device = "cpu",
        calibration: Calibration | None = None,
    ):
        self.metadata = dict(metadata)
        self.metadata.pop("calibration", None)
        self.calibration = calibration
        self.path: Path | None = None
        self.notes: list[str] = []
        """Notes of the identity checks made so far (accepted mismatches, identities not recorded)."""
        self._domain: Domain | None = None
        self.device = torch.device(device)
        self.net = net.to(self.device).eval()
        for p in self.net.parameters():
            p.requires_grad_(False)

    # ------------------------------------------------------------------ loading / saving
    @classmethod
    def load(
        cls,
        path: str | Path,
        scene: Any = None,
        device: str | torch.device = "cpu",
        allow_mismatch: bool = False,
    ) -> Surrogate:
        """Load a ``surrogate.pt`` or a ``morphnet-train`` Lightning ``.ckpt`` without unpickling objects.

        Args:
            path: the checkpoint.
            scene: optional Scene, shipped scene name or scene mapping the surrogate will be used for:
                its actuation names and physics must equal the checkpoint's (:meth:`check_scene`).
            device: ``"cpu"``, ``"cuda"``, …
            allow_mismatch: accept a scene of other physics (same actuation names), noted in
                :attr:`notes`.

        Raises:
            CheckpointError: a file with pickled objects, a corrupt file or a foreign checkpoint.
            SceneMismatchError: actuation layouts or the physics differ.
        """
        from morphnet.learning.net import MorphNet as _Net

        state, meta, tensors = read_checkpoint_tensors(path)
        try:
            net = _Net(meta["spec"])
            net.load_state_dict(state, strict=True)
        except (KeyError, TypeError, ValueError, RuntimeError) as exc:
            raise CheckpointError(f"{path}: weights do not match the stored network spec ({exc})") from None
        calibration = None
        if meta.get("calibration"):
            try:
                calibration = Calibration.from_checkpoint(tensors, meta["calibration"], str(path))
            except ValueError as exc:
                raise CheckpointError(str(exc)) from None
        sur = cls(net, meta, device, calibration)
        sur.path = Path(path)
        if calibration is not None:
            sur._check_calibration()
        if scene is not None:
            sur.check_scene(scene, allow_mismatch=allow_mismatch)
        return sur

    def _check_calibration(self) -> None:
        """A stored calibration of other physics than the training data's must say it was accepted."""
        assert self.calibration is not None
        mine, theirs = self.physics_hash, self.calibration.physics_hash
        recorded = self.identity.how == "recorded"  # a recomputed identity is not the record's own
        if recorded and mine and theirs and mine != theirs and self.calibration.mismatch is None:
            raise CheckpointError(
                f"{self.path}: the calibration was made on data of other physics (physics_hash "
                f"{theirs[:12]}…) than the training data ({mine[:12]}…) and does not record that this was "
                "accepted"
            )
        if self.calibration.mismatch:
            self.notes.append(f"calibration: {self.calibration.mismatch}")

    def save(self, path: str | Path, extra: Mapping[str, Any] | None = None) -> Path:
        """Write the self-describing ``surrogate.pt`` format (``extra`` is merged into the metadata), with
        the calibration, if any, as plain tensors."""
        meta = {**self.metadata, **(extra or {})}
        tensors = None
        if self.calibration is not None:
            meta["calibration"] = self.calibration.metadata()
            tensors = self.calibration.tensors()
        return write_checkpoint(path, self.net.state_dict(), meta, tensors)

    def to(self, device: str | torch.device) -> Surrogate:
        self.device = torch.device(device)
        self.net.to(self.device)
        return self

    # ------------------------------------------------------------------ metadata
    @property
    def strategies(self) -> list[str]:
        return list(self.metadata["strategies"])

    @property
    def actuation_names(self) -> list[str]:
        """The input columns in order (a step surrogate: ``B_x_before, …, B_x, …``)."""
        return list(self.metadata["actuation_names"])

    @property
    def input_fields(self) -> list[str]:
        """The dataset fields the network reads side by side (:func:`morphnet.data.format.input_fields`):
        ``["actuation"]`` for a static surrogate (and any checkpoint written before inputs were recorded),
        ``["actuation_before", "actuation"]`` for one trained on a step dataset."""
        inputs = self.metadata.get("inputs") or {}
        return [str(f) for f in inputs.get("fields") or ["actuation"]]

    def _expected_columns(self, actuation_names: Sequence[str]) -> list[str]:
        """The input columns of this surrogate for a scene or dataset of ``actuation_names`` (a
        points surrogate's features never match a scene's actuation)."""
        from morphnet.data.format import input_names

        if (self.metadata.get("inputs") or {}).get("kind", "actuation") != "actuation":
            return [str(n) for n in actuation_names]
        return input_names([str(n) for n in actuation_names], self.input_fields)

    def require_static(self, what: str) -> None:
        """Refuse ``what`` (an exact solve, a ranking of static equilibria) for a surrogate whose labels are
        not the classes of static equilibria (one trained on a step dataset, whatever its input fields)."""
        kind = (self.metadata.get("data") or {}).get("kind", "static")
        if kind == "steps" or self.input_fields != ["actuation"]:
            raise ValueError(
                f"{what}: the {self._where()} predicts the class after an actuation step (inputs "
                f"{', '.join(self.input_fields)}), not the class of a static equilibrium, which {what} "
                "needs: use a surrogate trained on a static dataset"
            )

    @property
    def class_names(self) -> dict[str, list[str]]:
        return {s: list(v) for s, v in self.metadata["class_names"].items()}

    @property
    def scene_name(self) -> str:
        return str(self.metadata["scene"])

    @property
    def regression(self) -> str | None:
        return self.metadata["spec"].get("regression")

    @property
    def domain(self) -> Domain:
        """The training domain: recorded in the checkpoint, or — for a checkpoint written before domains
        were recorded — the actuation bounds of its scene (``domain.source == "scene bounds"``)."""
        if self._domain is None:
            recorded = self.metadata.get("domain")
            self._domain = Domain.from_json(recorded) if recorded else Domain.from_scene(self.scene())
        return self._domain

    @property
    def identity(self) -> Recorded:
        """The physics identity of the training data (:func:`morphnet.morphology.identity.recorded_identity`:
        recorded, recomputed from the recorded scene config of an older checkpoint, or unknown)."""
        if not hasattr(self, "_identity"):
            from morphnet.morphology.identity import recorded_identity

            self._identity = recorded_identity(self.metadata)
        return self._identity

    @property
    def scene_hash(self) -> str | None:
        """Hash of the training data's scene (None: unknown)."""
        return self.identity.scene_hash

    @property
    def physics_hash(self) -> str | None:
        """Hash of the training data's scene, solver and labeller (None: unknown)."""
        return self.identity.physics_hash

    def _where(self) -> str:
        return "surrogate checkpoint" + ("" if self.path is None else f" {self.path}")

    def _note(self, note: str | None) -> str | None:
        if note is not None and note not in self.notes:
            self.notes.append(note)
        return note

    def check_scene(self, scene: Any, allow_mismatch: bool = False) -> str | None:
        """Raise :class:`SceneMismatchError` unless ``scene`` (a Scene, a shipped scene's name or a scene
        mapping) has the checkpoint's actuation names and physics: robot, magnets, loads, actuation box and
        discretisation. ``allow_mismatch``: accept other physics with the same actuation names.

        Returns:
            None, or a note (an accepted mismatch, an identity not recorded) also kept in :attr:`notes`.
        """
        built = _as_scene(scene)
        name, names = built.name, [str(n) for n in built.actuation_names]
        if self._expected_columns(names) != self.actuation_names:
            raise SceneMismatchError(
                f"{self._where()} was trained on scene {self.scene_name!r} with actuation "
                f"{self.actuation_names}, but scene {name!r} has actuation {names}: refusing to predict "
                "for a different actuation layout"
            )
        from morphnet.morphology.identity import compare
        from morphnet.physics.identity import scene_identity

        return self._note(
            compare(
                self.identity,
                {"scene": scene_identity(built)},
                part="scene",
                what=f"{self._where()} (trained on scene {self.scene_name!r}) with scene {name!r}",
                recorded_as="in the checkpoint",
                allow_mismatch=allow_mismatch,
                error=SceneMismatchError,
            )
        )

    def check_data(self, data: str | Path | Mapping[str, Any], allow_mismatch: bool = False) -> str | None:
        """Raise :class:`SceneMismatchError` unless a dataset (a path, or its root attributes) holds the
        training data's physics: scene, solver and labeller (its labels mean what the checkpoint's do).

        Returns:
            None, or a note (an accepted mismatch, an identity not recorded) also kept in :attr:`notes`.
        """
        if isinstance(data, Mapping):
            attrs, name = dict(data), str(data.get("scene", "dataset"))
        else:
            from morphnet.data import read_attrs

            attrs, name = read_attrs(data), str(data)
        from morphnet.data.format import input_fields

        fields = input_fields(attrs)
        if fields != self.input_fields:
            kind = "step" if (self.metadata.get("data") or {}).get("kind") == "steps" else "static"
            raise SceneMismatchError(
                f"{name}: dataset with inputs {', '.join(fields)}, the {self._where()} reads "
                f"{', '.join(self.input_fields)} (trained on a {kind} dataset)"
            )
        if self._expected_columns(attrs.get("actuation_names", [])) != self.actuation_names:
            raise SceneMismatchError(
                f"{name}: dataset of scene {attrs.get('scene')!r} with actuation "
                f"{attrs.get('actuation_names')}, the {self._where()} expects {self.actuation_names}"
            )
        from morphnet.morphology.identity import compare, recorded_identity

        mine = self.identity.part("physics") or self.identity.part("scene")
        if mine is None:
            return self._note(
                f"{self._where()} records no physics identity: the physics of {name} was not compared "
                "(only its actuation names)"
            )
        return self._note(
            compare(
                recorded_identity(attrs),
                mine,
                part="physics" if "solver" in mine else "scene",
                what=f"{name} for the {self._where()}",
                recorded_as=f"in {Path(name).name}",
                here_as="in the checkpoint",
                allow_mismatch=allow_mismatch,
                error=SceneMismatchError,
            )
        )

    def scene(self) -> Scene:
        """The training data's scene, rebuilt from the stored scene config (or the shipped scene by name)."""

        cfg = self.metadata.get("scene_config")
        return Scene.from_config(cfg if cfg else self.scene_name)

    def __repr__(self) -> str:
        spec = self.metadata["spec"]
        return (
            f"Surrogate(scene={self.scene_name!r}, actuation={self.actuation_names}, "
            f"strategies={self.strategies}, mlp={spec['depth']}×{spec['hidden']}, "
            f"regression={spec.get('regression')}, device={self.device})"
        )

    # ------------------------------------------------------------------ prediction
    def _as_input(self, u: Tensor | np.ndarray | Sequence[Sequence[float]]) -> Tensor:
        t = u if isinstance(u, Tensor) else torch.as_tensor(np.asarray(u, dtype=np.float32))
        if t.ndim == 1:
            t = t.unsqueeze(0)
        n_u = len(self.actuation_names)
        if t.ndim != 2 or t.shape[1] != n_u:
            raise ValueError(
                f"u must have shape (B, {n_u}) for actuation {self.actuation_names}, got {tuple(t.shape)}"
            )
        require_finite(t, self.actuation_names)
        return t

    def logits(
        self, u: Tensor | np.ndarray, batch_size: int = 65536, differentiable: bool = False
    ) -> tuple[Tensor, Tensor | None]:
        """Raw network output ``(logits (B, ΣC), normalised regression (B, R) or None)`` on the device."""
        with torch.enable_grad() if differentiable else torch.inference_mode():
            return self._logits(self._as_input(u), batch_size)

    def _logits(self, t: Tensor, batch_size: int) -> tuple[Tensor, Tensor | None]:
        outs, regs = [], []
        for start in range(0, t.shape[0], batch_size):
            chunk = t[start : start + batch_size].to(self.device, torch.float32, non_blocking=True)
            lo, re = self.net(chunk)
            outs.append(lo)
            if re is not None:
                regs.append(re)
        if not outs:
            lo, re = self.net(torch.zeros(0, t.shape[1], device=self.device))
            outs.append(lo)
            if re is not None:
                regs.append(re)
        return torch.cat(outs), (torch.cat(regs) if regs else None)

    def predict(
        self,
        u: Tensor | np.ndarray,
        batch_size: int = 65536,
        differentiable: bool = False,
        *,
        fallback: str | None = None,
        error_rate: float | None = None,
        confidence: float | None = None,
    ) -> Prediction:
        """Class indices, names and probabilities per strategy (+ regression) of raw actuations ``u``.

        Args:
            u: ``(B, n_u)`` or ``(n_u,)`` finite actuations in the checkpoint's layout (SI units), numpy or
                torch on any device.
            batch_size: rows per forward pass.
            differentiable: keep the autograd graph, so that probabilities and regression outputs can be
                differentiated with respect to a tensor ``u`` (default: ``torch.inference_mode``, fastest).
            fallback: ``"exact"``: solve and label exactly the samples below the calibrated confidence
                threshold of ``error_rate`` and those outside the training domain (``Prediction.fallback``).
            error_rate: ``δ ∈ [0, 1]`` with ``fallback="exact"``: the returned labels of a sample are all
                exact with probability at least ``1 − δ`` (split-conformal; ``δ = 0``: every sample solved).
            confidence: ``1 − α ∈ (0, 1)``: the threshold holds the error rate below ``δ`` with probability
                ``1 − α`` over the calibration draw, not only on average (more samples fall back).

        Raises:
            ValueError: wrong shape, a non-finite entry (naming the sample and the column), a bad
                ``fallback``/``error_rate``, or ``δ > 0`` without a calibration.
        """
        if fallback is None:
            if error_rate is not None or confidence is not None:
                raise ValueError("error_rate and confidence need fallback='exact'")
            with torch.enable_grad() if differentiable else torch.inference_mode():
                return self._predict(self._as_input(u), batch_size)
        if fallback != "exact":
            raise ValueError(f"fallback must be None or 'exact', got {fallback!r}")
        if differentiable:
            raise ValueError("fallback='exact' is not differentiable (the exact labels are integers)")
        self.require_static("fallback='exact'")
        tau = self.threshold(error_rate, confidence)
        with torch.inference_mode():
            t = self._as_input(u)
            logits, _ = self._logits(t, batch_size)
            pred = self._predict(t, batch_size, logits)
            score = torch.stack(list(logit_margins(self.net.split_logits(logits)).values()), 1).amin(1)
        assert pred.in_domain is not None
        use_exact = ~pred.in_domain | ~(score >= tau)
        pred.fallback = use_exact
        rows = use_exact.nonzero()[:, 0]
        if rows.numel():
            _, labels = self.exact(t[rows.cpu()])
            self._replace(pred, rows, labels)
        return pred

    def _replace(self, pred: Prediction, rows: Tensor, labels: Mapping[str, MorseResult]) -> None:
        """Exact labels into the prediction's ``rows`` (one-hot probabilities)."""
        with torch.inference_mode():
            for s in self.strategies:
                count = labels[s].count.to(pred.classes[s].device)
                pred.classes[s][rows] = count
                probs = pred.probabilities[s]
                onehot = torch.zeros(rows.numel(), probs.shape[1], dtype=probs.dtype, device=probs.device)
                inside = count < probs.shape[1]
                onehot[inside.nonzero()[:, 0], count[inside]] = 1.0
                probs[rows] = onehot

    def threshold(self, error_rate: float | None, confidence: float | None = None) -> float:
        """The calibrated score threshold of ``error_rate`` (``inf`` for 0: every sample is solved), with
        ``confidence``: the high-probability rule of :mod:`morphnet.learning.calibration`.

        Raises:
            ValueError: ``error_rate`` missing or outside [0, 1], or ``δ > 0`` without a calibration.
        """
        if error_rate is None or not isinstance(error_rate, (int, float)) or not 0 <= error_rate <= 1:
            raise ValueError(f"fallback='exact' needs error_rate in [0, 1], got {error_rate!r}")
        if confidence is not None and not (isinstance(confidence, (int, float)) and 0 < confidence < 1):
            raise ValueError(f"confidence must be a number in (0, 1), got {confidence!r}")
        if error_rate == 0:
            return float("inf")
        if self.calibration is None:
            where = f" {self.path}" if self.path is not None else ""
            raise ValueError(
                f"surrogate{where} has no calibration, so no error rate above 0 can be guaranteed: calibrate "
                "it on held-out labelled data (Surrogate.calibrate(u, labels) then save, or morphnet-train "
                "with data.test_path=FILE), or use error_rate=0 (every sample solved exactly)"
            )
        return self.calibration.threshold(float(error_rate), self.strategies, confidence)

    def calibrate(
        self,
        u: Tensor | np.ndarray,
        labels: Mapping[str, Any],
        source: str = "",
        batch_size: int = 65536,
        *,
        identity: Recorded | Mapping[str, Any] | None = None,
        allow_mismatch: bool = False,
    ) -> Calibration:
        """Record the split-conformal calibration on held-out samples (never used for training).

        Args:
            u: ``(n, n_u)`` actuations.
            labels: ``{strategy: (n,) int}`` exact Morse counts for every strategy of the surrogate
                (negative: unlabelled, left out).
            source: a note for the record (e.g. the file name).
            identity: the physics identity of the calibration data (a
                :class:`~morphnet.morphology.identity.Recorded`, a dataset's attributes or an identity
                description): compared with the checkpoint's, a mismatch refused (:class:`SceneMismatchError`)
                unless ``allow_mismatch`` — then recorded in the calibration.

        Returns:
            the :class:`Calibration` (also kept in :attr:`calibration` and written by :meth:`save`);
            samples outside the training domain are left out (they are always solved).
        """
        missing = [s for s in self.strategies if s not in labels]
        if missing:
            raise ValueError(f"labels: no labels for strategy {missing[0]!r}")
        data_hash, mismatch = self._calibration_identity(identity, source, allow_mismatch)
        with torch.inference_mode():
            t = self._as_input(u)
            logits, _ = self._logits(t, batch_size)
            heads = self.net.split_logits(logits)
            margins = logit_margins(heads)
            y = {
                s: torch.as_tensor(np.asarray(labels[s]), device=logits.device).long()
                for s in self.strategies
            }
            keep = self.domain.contains(t).to(logits.device)
            for s in self.strategies:
                if y[s].shape != (t.shape[0],):
                    raise ValueError(
                        f"labels[{s!r}] must have shape ({t.shape[0]},), got {tuple(y[s].shape)}"
                    )
                keep &= y[s] >= 0
            scores = torch.stack([margins[s] for s in self.strategies], 1)[keep]
            correct = torch.stack([heads[s].argmax(1) == y[s] for s in self.strategies], 1)[keep]
        self.calibration = Calibration(
            self.strategies, scores.float().cpu(), correct.cpu(), source, data_hash, mismatch
        )
        return self.calibration

    def _calibration_identity(
        self, identity: Recorded | Mapping[str, Any] | None, source: str, allow_mismatch: bool
    ) -> tuple[str | None, str | None]:
        """``(physics_hash of the calibration data, accepted mismatch note)``; refuses other physics."""
        from morphnet.morphology.identity import Recorded, compare, recorded_identity

        if identity is None:
            return None, None
        rec = identity if isinstance(identity, Recorded) else recorded_identity(identity)
        if rec.identity is None and isinstance(identity, Mapping) and "scene" in identity:
            rec = Recorded(dict(identity), "recorded")
        mine = self.identity.part("physics")
        if mine is None:
            return rec.physics_hash, None
        note = compare(
            rec,
            mine,
            part="physics",
            what=f"calibration data {source or ''}".rstrip() + f" for the {self._where()}",
            recorded_as="in the calibration data",
            here_as="in the checkpoint",
            allow_mismatch=allow_mismatch,
            error=SceneMismatchError,
        )
        accepted = note if note is not None and ACCEPTED in note else None
        return rec.physics_hash, accepted

    def exact(
        self,
        u: Tensor | np.ndarray,
        scene: Any = None,
        solver: Mapping[str, Any] | None = None,
        allow_mismatch: bool = False,
    ) -> tuple[Equilibrium, dict[str, MorseResult]]:
        """Solve and label ``u (B, n_u)`` exactly with the checkpoint's scene (or ``scene``: a Scene or a
        shipped scene's name, checked by :meth:`check_scene` with ``allow_mismatch``), solver (``solver``:
        overrides) and labeller settings; refused for a step surrogate (its labels are not static ones)."""
        from morphnet.morphology.certify import label_equilibria
        from morphnet.physics.equilibrium import SolverOptions

        self.require_static("exact")
        if scene is None:
            sc = self._exact_scene()
        else:
            sc = _as_scene(scene)
            self.check_scene(sc, allow_mismatch=allow_mismatch)
        meta = self.metadata
        dtype = torch.float64 if meta.get("dtype", "float64") == "float64" else torch.float32
        options = SolverOptions.from_mapping(
            {**(meta.get("solver") or {}), **dict(solver or {})}, dtype, "cpu"
        )
        lab = meta.get("labeller") or {}
        kwargs = {k: lab[k] for k in ("tol", "n_directions", "tau") if k in lab}
        uu = u.detach().cpu().double() if isinstance(u, Tensor) else np.asarray(u, dtype=np.float64)
        eq = sc.solve(uu, options=options)
        return eq, label_equilibria(sc, eq, self.strategies, options=options, **kwargs)[0]

    def _exact_scene(self) -> Scene:
        """The scene of :meth:`exact` (built once)."""
        if not hasattr(self, "_scene_cache"):
            self._scene_cache = self.scene()
        return self._scene_cache

    def _predict(self, t: Tensor, batch_size: int, logits: Tensor | None = None) -> Prediction:
        reg = None
        if logits is None:
            logits, reg = self._logits(t, batch_size)
        probs = {s: p.softmax(dim=1) for s, p in self.net.split_logits(logits).items()}
        classes = {s: p.argmax(dim=1) for s, p in probs.items()}
        return Prediction(
            classes=classes,
            probabilities=probs,
            class_names=self.class_names,
            regression=None if reg is None else self.net.denormalise(reg),
            regression_name=self.regression,
            in_domain=self.domain.contains(t).to(logits.device),
        )

    def warm_start(self, u: Tensor | np.ndarray, dtype: torch.dtype = torch.float64) -> Tensor:
        """Predicted joint coordinates ``θ (B, N, d)`` (a warm start for the exact solvers).

        Raises:
            ValueError: no ``theta`` regression head (train with ``model.regression=theta``).
        """
        if self.regression != "theta":
            raise ValueError(
                f"this surrogate predicts {self.regression or 'no regression target'}, not theta: train it "
                "with model.regression=theta for warm starts"
            )
        reg = self.predict(u).regression
        assert reg is not None
        return reg.to(dtype)
