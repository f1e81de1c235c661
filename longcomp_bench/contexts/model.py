"""The fitted context model: one latent space per (axis, object type) and its k-means centres.

``fit_contexts`` trains, for every object type in the fitting set and for each axis (ego,
social), a standardizer, a DEC-regularised autoencoder and the final k = 11 k-means centres on
its latents. A type with too few fitting agents gets the PCA fallback instead (see
``ContextFallbackWarning``). ``ContextModel.encode`` gives the latents z_e, z_s; ``predict`` the
labels ``"<TYPE>/<cluster>"``.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final, Literal

import numpy as np
import torch
from sklearn.metrics import adjusted_rand_score, silhouette_score

from longcomp_bench.contexts.arrays import load_arrays, save_arrays
from longcomp_bench.contexts.autoencoder import (
    MLPAutoencoder,
    anchor_partition,
    derive_seed,
    fixed_threads,
    kmeans_centres,
    train_dec_autoencoder,
)
from longcomp_bench.contexts.config import AXES, ContextConfig
from longcomp_bench.contexts.scaler import Standardizer
from longcomp_bench.core.shards import marker_path, run_shard
from longcomp_bench.errors import LongCompError
from longcomp_bench.features.schema import VectorSchema
from longcomp_bench.features.table import FeatureTable
from longcomp_bench.io.atomic import atomic_write_text
from longcomp_bench.io.scenario import FOCAL_TYPES
from longcomp_bench.provenance import build_environment
from longcomp_bench.typing import (
    BoolArray,
    Float32Array,
    Float64Array,
    FloatArray,
    Int64Array,
    IntArray,
    StrArray,
)

if TYPE_CHECKING:
    from longcomp_bench.parallel import Executor

Method = Literal["autoencoder", "pca_fallback"]
# 2: latents computed in float64 (1: float32); format 1 models still load.
MODEL_FORMAT_VERSION: Final = 2
READABLE_FORMAT_VERSIONS: Final = (1, 2)
# Relative label margin (``border_margin``) below which an agent counts as on a cluster border:
# six orders of magnitude above the float64 rounding of its latent.
BORDER_TOLERANCE: Final = 1e-9
_MANIFEST: Final = "spaces.json"
_SPACE_FILE: Final = "space.json"


class ContextModelError(LongCompError, ValueError):
    """Features cannot be fitted or labelled by a context model (bad rows, unknown type, schema)."""


class ContextFallbackWarning(UserWarning):
    """A type had too few fitting agents for an autoencoder and got the PCA + k-means fallback."""


def context_label(object_type: str, cluster: int) -> str:
    """The context label of a cluster, e.g. ``"VEHICLE/7"``."""
    return f"{object_type}/{cluster}"


def nearest_centre(z: FloatArray, centres: Float64Array) -> Int64Array:
    """(N,) index of the closest centre (Euclidean; ties go to the lower index).

    Args:
        z: (N, L) latents.
        centres: (K, L) cluster centres.
    """
    z64 = np.asarray(z, dtype=np.float64)
    # One exact squared distance per centre (K is small) rather than a BLAS product, whose
    # rounding may depend on the thread count.
    sq_dist = np.stack([((z64 - centre) ** 2).sum(axis=1) for centre in centres], axis=1)
    return np.argmin(sq_dist, axis=1).astype(np.int64)


def border_margin(z: FloatArray, centres: Float64Array) -> Float64Array:
    """(N,) relative margin ``(d2 - d1) / (d2 + d1)`` of each agent's label, in [0, 1].

    ``d1`` and ``d2`` are the squared distances to the nearest and the second-nearest centre; a
    margin of 0 puts the agent exactly on a cluster border. Latents are computed in float64, so
    another CPU moves them by about 1e-15 relative: only an agent whose margin is below
    ``BORDER_TOLERANCE`` could change its label there. 1 where the space has a single centre.
    """
    if centres.shape[0] < 2:
        return np.ones(z.shape[0])
    z64 = np.asarray(z, dtype=np.float64)
    sq_dist = np.stack([((z64 - centre) ** 2).sum(axis=1) for centre in centres], axis=1)
    two = np.partition(sq_dist, 1, axis=1)[:, :2]
    total = two.sum(axis=1)
    return np.where(total > 0, (two[:, 1] - two[:, 0]) / np.where(total > 0, total, 1.0), 0.0)


def _pca_fit(x: FloatArray, n_components: int) -> tuple[Float64Array, Float64Array]:
    """Mean (D,) and sign-normalised principal axes (C, D) of ``x`` (N, D), by SVD."""
    x64 = np.asarray(x, dtype=np.float64)
    mean = x64.mean(axis=0)
    _, _, vt = np.linalg.svd(x64 - mean, full_matrices=False)
    components = vt[:n_components]
    # SVD fixes each axis only up to sign; make the largest-magnitude loading positive.
    signs = np.sign(components[np.arange(components.shape[0]), np.abs(components).argmax(axis=1)])
    return mean, components * np.where(signs == 0, 1.0, signs)[:, None]


@dataclass(eq=False)
class LatentSpace:
    """The fitted space of one (axis, object type).

    Attributes:
        axis: ``ego`` or ``social``.
        object_type: ``VEHICLE`` / ``PEDESTRIAN`` / ``CYCLIST`` (any type of the fitting set).
        method: ``autoencoder`` or ``pca_fallback``.
        scaler: standardization fitted on this type's fitting rows.
        centres: (K', L) final k-means centres; K' = k unless the fallback had fewer distinct agents.
        latent_dim: L.
        autoencoder: the trained model (``autoencoder`` method).
        pca_mean / pca_components: (D,) and (C, D), C <= L (``pca_fallback`` method).
        report: n_fit, silhouette, cluster sizes, parameters, training history.
    """

    axis: str
    object_type: str
    method: Method
    scaler: Standardizer
    centres: Float64Array
    latent_dim: int
    autoencoder: MLPAutoencoder | None = None
    pca_mean: Float64Array | None = None
    pca_components: Float64Array | None = None
    report: dict[str, Any] | None = None

    @property
    def key(self) -> str:
        """``<axis>/<object type>``, the space's name in files and reports."""
        return f"{self.axis}/{self.object_type}"

    @property
    def n_clusters(self) -> int:
        """Number of contexts (k-means centres) of the space."""
        return int(self.centres.shape[0])

    def encode(self, x: FloatArray, block_size: int = 65_536, num_threads: int = 1) -> Float64Array:
        """(N, D) raw feature vectors -> (N, L) float64 latents, ``block_size`` rows at a time.

        Standardization, the encoder (or the PCA projection) and therefore the labels are
        computed in float64 (see ``MLPAutoencoder.encode_array``); ``num_threads`` torch threads
        are used.
        """
        z = np.zeros((x.shape[0], self.latent_dim), dtype=np.float64)
        with fixed_threads(num_threads):
            for start in range(0, x.shape[0], block_size):
                x_std = self.scaler.transform(x[start : start + block_size], dtype=np.float64)
                if self.method == "autoencoder":
                    assert self.autoencoder is not None
                    z[start : start + block_size] = self.autoencoder.encode_array(x_std)
                else:
                    assert self.pca_mean is not None and self.pca_components is not None
                    z[start : start + block_size, : self.pca_components.shape[0]] = (
                        x_std - self.pca_mean
                    ) @ self.pca_components.T
        return z

    def assign(self, z: FloatArray) -> Int64Array:
        """(N, L) latents -> (N,) cluster ids."""
        return nearest_centre(z, self.centres)

    def describe(self) -> dict[str, Any]:
        """Method, widths and report (strict JSON)."""
        ae = self.autoencoder
        return {
            "axis": self.axis,
            "object_type": self.object_type,
            "method": self.method,
            "input_dim": ae.input_dim if ae else self.scaler.dim,
            "hidden": list(ae.hidden) if ae else [],
            "report": json_safe(self.report),
        }

    def save(self, folder: str | os.PathLike[str], *, include_decoder: bool = True) -> None:
        """Write ``scaler.npz``, ``weights.npz`` and ``space.json`` into ``folder``.

        Args:
            folder: the space's folder.
            include_decoder: also save the decoder half of the autoencoder. Labelling needs only
                the encoder; a model shipped with a frozen benchmark leaves the decoder out.
        """
        root = Path(folder)
        root.mkdir(parents=True, exist_ok=True)
        self.scaler.save(root / "scaler.npz")
        arrays: dict[str, np.ndarray] = {"centres": self.centres}
        if self.autoencoder is not None:
            state = self.autoencoder.state_dict()
            arrays.update(
                {
                    f"ae.{k}": v.detach().numpy()
                    for k, v in state.items()
                    if include_decoder or k.startswith("encoder.")
                }
            )
        else:
            assert self.pca_mean is not None and self.pca_components is not None
            arrays.update({"pca.mean": self.pca_mean, "pca.components": self.pca_components})
        save_arrays(root / "weights.npz", arrays)
        # Key order kept (not sorted): a loaded report then serialises exactly like a fresh one.
        atomic_write_text(root / _SPACE_FILE, json.dumps(self.describe(), indent=1) + "\n")

    @classmethod
    def load(cls, folder: str | os.PathLike[str], latent_dim: int, dropout: float) -> LatentSpace:
        """Read a space written by ``save`` (with or without its decoder)."""
        root = Path(folder)
        entry = json.loads((root / _SPACE_FILE).read_text())
        arrays = load_arrays(root / "weights.npz")
        report = {
            k: float("nan") if k == "silhouette" and v is None else v for k, v in entry["report"].items()
        }
        space = cls(
            entry["axis"],
            entry["object_type"],
            entry["method"],
            Standardizer.load(root / "scaler.npz"),
            arrays["centres"].astype(np.float64),
            latent_dim,
            report=report,
        )
        if entry["method"] == "autoencoder":
            model = MLPAutoencoder(entry["input_dim"], entry["hidden"], latent_dim, dropout)
            state = {k[3:]: torch.from_numpy(v) for k, v in arrays.items() if k.startswith("ae.")}
            if any(k.startswith("decoder.") for k in state):
                model.load_state_dict(state)
            else:
                model.encoder.load_state_dict({k[len("encoder.") :]: v for k, v in state.items()})
                model.drop_decoder()
            space.autoencoder = model.eval()
        else:
            space.pca_mean = arrays["pca.mean"]
            space.pca_components = arrays["pca.components"]
        return space


def _silhouette(z: FloatArray, labels: Int64Array, max_samples: int, seed: int) -> float:
    """Silhouette of ``labels`` on ``z``; NaN when it is undefined (fewer than 2 clusters or all singletons)."""
    n_labels = np.unique(labels).size
    if n_labels < 2 or n_labels >= labels.size:
        return float("nan")
    sample = max_samples if labels.size > max_samples else None
    return float(silhouette_score(z.astype(np.float64), labels, sample_size=sample, random_state=seed))


def _fit_space(
    axis: str,
    object_type: str,
    x: FloatArray,
    scaled: BoolArray,
    config: ContextConfig,
    seed: int | None = None,
    warn: bool = True,
) -> LatentSpace:
    """Fit one (axis, type) space on its fitting rows ``x`` (N, D).

    ``seed`` defaults to the space's own, ``derive_seed(config.seed, "<axis>/<type>")``.
    """
    seed = derive_seed(config.seed, f"{axis}/{object_type}") if seed is None else seed
    n = int(x.shape[0])
    scaler = Standardizer.fit(x, scaled, config.std_floor)
    x_std = scaler.transform(x)
    k = config.n_clusters

    if n < config.fallback_threshold:
        n_components = min(config.latent_dim, n, x.shape[1])
        pca_mean, pca_components = _pca_fit(scaler.transform(x, dtype=np.float64), n_components)
        space = LatentSpace(
            axis,
            object_type,
            "pca_fallback",
            scaler,
            np.zeros((1, config.latent_dim)),
            config.latent_dim,
            pca_mean=pca_mean,
            pca_components=pca_components,
        )
        z = space.encode(x, config.block_size, config.num_threads)
        k_eff = min(k, int(np.unique(z, axis=0).shape[0]))
        space.centres = (
            kmeans_centres(z, k_eff, seed, config.kmeans_n_init)
            if k_eff >= 2
            else z.astype(np.float64).mean(axis=0, keepdims=True)
        )
        if warn:
            warnings.warn(
                f"{axis} contexts of {object_type}: only {n} fitting agents (fewer than k x "
                f"{config.min_agents_per_cluster} = {config.fallback_threshold}); using k-means with k={k_eff} "
                f"on the first {n_components} principal components of the standardized features",
                ContextFallbackWarning,
                stacklevel=3,
            )
        labels = space.assign(z)
        space.report = {
            "method": "pca_fallback",
            "n_fit": n,
            "n_heldout": 0,
            "n_clusters": k_eff,
            "silhouette": _silhouette(z, labels, config.silhouette_max_samples, seed),
            "silhouette_on": "fit",
            "cluster_sizes": np.bincount(labels, minlength=k_eff).tolist(),
            "parameters": 0,
            "hidden": [],
            "input_dim": int(x.shape[1]),
            "pca_components": n_components,
        }
        return space

    order = np.random.default_rng(seed).permutation(n)
    n_val = min(max(1, int(round(n * config.val_fraction))), n - k)
    val_rows, train_rows = np.sort(order[:n_val]), np.sort(order[n_val:])
    hidden = config.hidden_for(axis, n, int(x.shape[1]))
    anchor = None
    if config.dec_init == "anchor":
        anchor = anchor_partition(x_std[train_rows], k, config.latent_dim, config.seed, config.kmeans_n_init)
    model, history = train_dec_autoencoder(x_std[train_rows], x_std[val_rows], hidden, config, seed, anchor)
    space = LatentSpace(
        axis,
        object_type,
        "autoencoder",
        scaler,
        np.zeros((1, config.latent_dim)),
        config.latent_dim,
        autoencoder=model,
    )
    z = space.encode(x, config.block_size, config.num_threads)
    space.centres = kmeans_centres(z[train_rows], k, seed, config.kmeans_n_init, anchor)
    labels = space.assign(z)
    space.report = {
        "method": "autoencoder",
        "n_fit": n,
        "n_heldout": int(n_val),
        "n_clusters": k,
        "silhouette": _silhouette(z[val_rows], labels[val_rows], config.silhouette_max_samples, seed),
        "silhouette_on": "heldout",
        "cluster_sizes": np.bincount(labels, minlength=k).tolist(),
        "parameters": model.num_parameters(),
        "hidden": list(hidden),
        "input_dim": int(x.shape[1]),
        "training": history.to_dict(),
    }
    return space


def _ordered_types(types: StrArray) -> list[str]:
    """Distinct types, focal types first in their canonical order, then any others sorted."""
    present = set(types.tolist())
    return [t for t in FOCAL_TYPES if t in present] + sorted(present - set(FOCAL_TYPES))


def _subset_rows(features: FeatureTable, subset: BoolArray | IntArray | None) -> Int64Array:
    n = len(features)
    if subset is None:
        return np.arange(n, dtype=np.int64)
    chosen = np.asarray(subset)
    if chosen.dtype == bool:
        if chosen.shape != (n,):
            raise ContextModelError(
                f"subset mask has shape {chosen.shape}, expected ({n},) for the feature table"
            )
        return np.flatnonzero(chosen).astype(np.int64)
    if not np.issubdtype(chosen.dtype, np.integer) or chosen.ndim != 1:
        raise ContextModelError(
            f"subset must be a boolean mask or 1-D integer row indices, got {chosen.dtype} "
            f"with shape {chosen.shape}"
        )
    if chosen.size and (chosen.min() < 0 or chosen.max() >= n):
        raise ContextModelError(
            f"subset row indices must lie in [0, {n}), got [{chosen.min()}, {chosen.max()}]"
        )
    return np.unique(chosen).astype(np.int64)


def _check_finite(features: FeatureTable, rows: Int64Array) -> None:
    for axis, values in (("ego", features.ego), ("social", features.social)):
        bad = ~np.isfinite(values[rows]).all(axis=1)
        if bad.any():
            first = rows[np.flatnonzero(bad)[0]]
            raise ContextModelError(
                f"{int(bad.sum())} agents have non-finite {axis} features, e.g. "
                f"({features.scenario_id[first]}, {int(features.track_id[first])})"
            )


def json_safe(value: Any) -> Any:
    """Replace NaN floats by None, recursively, so reports are strict JSON."""
    if isinstance(value, float) and not np.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    return value


@dataclass(frozen=True, eq=False)
class ContextAssignments:
    """Latents and labels of N agents, in the row order of the feature table.

    Attributes:
        z_e / z_s: (N, L) float32 ego / social latents.
        c_e / c_s: (N,) ego / social labels ``"<TYPE>/<cluster>"``.
    """

    z_e: Float32Array
    z_s: Float32Array
    c_e: StrArray
    c_s: StrArray
    margin_e: Float64Array
    margin_s: Float64Array

    def near_border(self, tolerance: float | None = None) -> dict[str, int]:
        """Agents whose ego / social label lies near a cluster border.

        Within ``tolerance`` (default ``BORDER_TOLERANCE``) of it (``border_margin``): the only ones another
        CPU could label otherwise.
        """
        tol = BORDER_TOLERANCE if tolerance is None else tolerance
        return {"ego": int((self.margin_e < tol).sum()), "social": int((self.margin_s < tol).sum())}


class ContextModel:
    """Fitted ego and social latent spaces for every object type of the fitting set."""

    def __init__(
        self,
        config: ContextConfig,
        ego_schema: VectorSchema,
        social_schema: VectorSchema,
        spaces: dict[str, LatentSpace],
        n_fit: int,
        environment: dict[str, Any] | None = None,
    ) -> None:
        self.config = config
        self.ego_schema = ego_schema
        self.social_schema = social_schema
        self.spaces = spaces
        self.n_fit = n_fit
        # Library versions and CPU of the fit (``provenance.build_environment``); None when unknown.
        self.environment = environment

    @property
    def object_types(self) -> list[str]:
        """Types with fitted spaces, in canonical order."""
        return _ordered_types(np.array([s.object_type for s in self.spaces.values()]))

    def space(self, axis: str, object_type: str) -> LatentSpace:
        """The fitted space of ``axis`` and ``object_type``; ``ContextModelError`` when the model has none."""
        try:
            return self.spaces[f"{axis}/{object_type}"]
        except KeyError:
            raise ContextModelError(
                f"the context model has no {axis} space for object type {object_type!r}; "
                f"fitted types: {self.object_types}"
            ) from None

    @property
    def report(self) -> dict[str, Any]:
        """Per (axis, type): method, silhouette (held-out), cluster sizes on the fitting set, sizes."""
        return json_safe(
            {
                "n_fit": self.n_fit,
                "config": self.config.to_dict(),
                "spaces": {key: space.report for key, space in self.spaces.items()},
            }
        )

    def stability(self) -> dict[str, dict[str, Any]]:
        """Per space: how stable its clustering is, next to its silhouette.

        ``ari_between_fits``: adjusted Rand index between the labels of the independent seeded
        fits (``config.n_fits``); ``ari_bootstrap_vs_chosen``: between the kept fit's labels and
        those of fits on bootstrap resamples (``config.stability_bootstraps``); each as
        ``{"mean", "min", "max"}`` over the pairs, or None when not measured. A fallback space is
        deterministic (``"deterministic": true``).
        """
        out: dict[str, dict[str, Any]] = {}
        for key, space in self.spaces.items():
            report = space.report or {}
            stability = report.get("stability") or {}
            out[key] = {
                "silhouette": report.get("silhouette"),
                "n_fits": stability.get("n_fits", 1),
                "ari_between_fits": (stability.get("ari_between_fits") or {}).get("mean"),
                "ari_between_fits_min": (stability.get("ari_between_fits") or {}).get("min"),
                "ari_bootstrap": (stability.get("ari_bootstrap_vs_chosen") or {}).get("mean"),
                "deterministic": bool(stability.get("deterministic", space.method == "pca_fallback")),
            }
        return json_safe(out)

    def silhouettes(self) -> dict[str, float]:
        """``{"ego/VEHICLE": 0.41, ...}``; NaN where undefined."""
        return {
            key: float(s.report["silhouette"])
            if s.report and s.report["silhouette"] is not None
            else float("nan")
            for key, s in self.spaces.items()
        }

    def _check_schema(self, features: FeatureTable) -> None:
        for axis, mine, theirs in (
            ("ego", self.ego_schema, features.ego_schema),
            ("social", self.social_schema, features.social_schema),
        ):
            if mine.names != theirs.names:
                raise ContextModelError(
                    f"the {axis} schema of the features ({theirs.dim} columns) differs from the one the "
                    f"context model was fitted on ({mine.dim} columns)"
                )

    def assign(self, features: FeatureTable) -> ContextAssignments:
        """Latents and labels of every row of ``features``."""
        self._check_schema(features)
        n, latent = len(features), self.config.latent_dim
        z_e = np.zeros((n, latent), dtype=np.float32)
        z_s = np.zeros((n, latent), dtype=np.float32)
        c_e = np.empty(n, dtype=object)
        c_s = np.empty(n, dtype=object)
        margin_e = np.ones(n)
        margin_s = np.ones(n)
        fitted = set(self.object_types)
        unknown = ~np.isin(features.object_type, list(fitted))
        if unknown.any():
            first = int(np.flatnonzero(unknown)[0])
            raise ContextModelError(
                f"{int(unknown.sum())} agents have an object type the context model was not fitted on, e.g. "
                f"({features.scenario_id[first]}, {int(features.track_id[first])}) of type "
                f"{features.object_type[first]!r}; fitted types: {self.object_types}"
            )
        _check_finite(features, np.arange(n, dtype=np.int64))
        for object_type in _ordered_types(features.object_type):
            rows = np.flatnonzero(features.object_type == object_type)
            for axis, values, z_out, c_out, m_out in (
                ("ego", features.ego, z_e, c_e, margin_e),
                ("social", features.social, z_s, c_s, margin_s),
            ):
                space = self.space(axis, object_type)
                z = space.encode(values[rows], self.config.block_size, self.config.num_threads)
                z_out[rows] = z
                c_out[rows] = np.char.add(f"{object_type}/", space.assign(z).astype(str))
                m_out[rows] = border_margin(z, space.centres)
        return ContextAssignments(
            z_e=z_e, z_s=z_s, c_e=c_e.astype(str), c_s=c_s.astype(str), margin_e=margin_e, margin_s=margin_s
        )

    def encode(self, features: FeatureTable) -> tuple[Float32Array, Float32Array]:
        """(N, L) ego latents z_e and (N, L) social latents z_s, float32."""
        out = self.assign(features)
        return out.z_e, out.z_s

    def predict(self, features: FeatureTable) -> tuple[StrArray, StrArray]:
        """(N,) ego labels c_e and (N,) social labels c_s, e.g. ``"VEHICLE/7"``."""
        out = self.assign(features)
        return out.c_e, out.c_s

    def save(self, directory: str | os.PathLike[str], *, include_decoder: bool = True) -> Path:
        """Write the model to ``directory`` (pickle-free: JSON and ``.npz``); returns the folder.

        ``spaces.json`` records the format, the spaces and the environment that fitted the model
        (library versions, CPU). ``include_decoder=False`` writes a labelling-only model, about
        half the size, as shipped with a frozen benchmark.
        """
        root = Path(directory)
        root.mkdir(parents=True, exist_ok=True)
        atomic_write_text(root / "config.json", self.config.to_json() + "\n")
        atomic_write_text(root / "ego_schema.json", self.ego_schema.to_json() + "\n")
        atomic_write_text(root / "social_schema.json", self.social_schema.to_json() + "\n")
        entries = []
        for i, space in enumerate(self.spaces.values()):
            folder = f"{i:02d}_{space_folder(space.axis, space.object_type)}"
            space.save(root / folder, include_decoder=include_decoder)
            entries.append({"key": space.key, "method": space.method, "folder": folder})
        manifest = {
            "format_version": MODEL_FORMAT_VERSION,
            "n_fit": self.n_fit,
            "spaces": entries,
            "decoder_included": include_decoder,
            "environment": self.environment,
        }
        atomic_write_text(root / "report.json", json.dumps(self.report, indent=1, sort_keys=True) + "\n")
        # The manifest goes last: a folder with a manifest holds a complete model.
        atomic_write_text(root / _MANIFEST, json.dumps(manifest, indent=1, sort_keys=True) + "\n")
        return root

    @classmethod
    def load(cls, directory: str | os.PathLike[str]) -> ContextModel:
        """Read a model written by ``save``."""
        root = Path(directory)
        manifest_path = root / _MANIFEST
        if not manifest_path.is_file():
            raise ContextModelError(f"{root} is not a saved context model: {_MANIFEST} is missing")
        manifest = json.loads(manifest_path.read_text())
        if manifest.get("format_version") not in READABLE_FORMAT_VERSIONS:
            raise ContextModelError(
                f"{manifest_path}: unsupported format_version {manifest.get('format_version')}"
            )
        config = ContextConfig.from_dict(json.loads((root / "config.json").read_text()))
        ego_schema = VectorSchema.from_dict(json.loads((root / "ego_schema.json").read_text()))
        social_schema = VectorSchema.from_dict(json.loads((root / "social_schema.json").read_text()))
        spaces: dict[str, LatentSpace] = {}
        for entry in manifest["spaces"]:
            space = LatentSpace.load(root / entry["folder"], config.latent_dim, config.dropout)
            spaces[space.key] = space
        return cls(
            config,
            ego_schema,
            social_schema,
            spaces,
            int(manifest["n_fit"]),
            environment=manifest.get("environment"),
        )


def space_folder(axis: str, object_type: str) -> str:
    """File-system-safe folder name of a space, e.g. ``ego_VEHICLE``."""
    return f"{axis}_{re.sub(r'[^A-Za-z0-9_]', '_', object_type)}"


def space_fingerprint(
    config: ContextConfig, axis: str, object_type: str, schema: VectorSchema, x: FloatArray, fit: str = ""
) -> str:
    """sha256 identifying one fit of one space.

    Over the format, config, schema, the fit's name (``""`` for the space's first seeded fit, ``"fit-2"``,
    ``"bootstrap-0"``, ...) and the fitting rows ``x`` (N, D).
    """
    digest = hashlib.sha256()
    for part in (
        str(MODEL_FORMAT_VERSION),
        config.to_json(),
        axis,
        object_type,
        json.dumps(schema.names),
        fit,
    ):
        digest.update(part.encode("utf-8"))
        digest.update(b"\0")
    digest.update(np.ascontiguousarray(x, dtype=np.float32).tobytes())
    return digest.hexdigest()


@dataclass(frozen=True)
class _FitJob:
    """One fit of one space, as a picklable task for an executor.

    ``fit`` is ``("seed", j)`` for the j-th seeded fit (j = 0 is the space's own seed, so one fit
    reproduces the single-fit procedure exactly) or ``("bootstrap", b)`` for a fit on the b-th
    bootstrap resample of ``x``.
    """

    axis: str
    object_type: str
    x: np.ndarray
    scaled: np.ndarray
    config: ContextConfig
    fit: tuple[str, int]
    folder: str | None
    fingerprint: str | None

    @property
    def name(self) -> str:
        return f"{self.fit[0]}-{self.fit[1]}"


def _fit_seed(config: ContextConfig, key: str, fit: tuple[str, int]) -> int:
    kind, index = fit
    if kind == "seed" and index == 0:
        return derive_seed(config.seed, key)
    return derive_seed(config.seed, f"{key}/{kind}-{index}")


def _run_fit(job: _FitJob) -> LatentSpace:
    """Fit (or load from its checkpoint) one space; module level, so process pools can run it."""
    key = f"{job.axis}/{job.object_type}"
    seed = _fit_seed(job.config, key, job.fit)
    x = job.x
    if job.fit[0] == "bootstrap":
        x = x[np.random.default_rng(seed).integers(0, x.shape[0], x.shape[0])]

    def fit() -> LatentSpace:
        return _fit_space(
            job.axis, job.object_type, x, job.scaled, job.config, seed=seed, warn=job.fit == ("seed", 0)
        )

    if job.folder is None or job.fingerprint is None:
        return fit()
    folder = Path(job.folder)

    def build() -> dict[str, Any]:
        fit().save(folder)
        return {"fit": job.name}

    run_shard(
        marker_path(folder),
        job.fingerprint,
        build,
        outputs=[folder / _SPACE_FILE],
        label=f"context space {key} ({job.name})",
    )
    return LatentSpace.load(folder, job.config.latent_dim, job.config.dropout)


def _fit_sample(config: ContextConfig, key: str, n: int) -> Int64Array:
    """Rows of the type's fitting agents a space is fitted on: all, or a seeded uniform sample."""
    if not config.max_fit_agents or n <= config.max_fit_agents:
        return np.arange(n, dtype=np.int64)
    rng = np.random.default_rng(derive_seed(config.seed, f"{key}/sample"))
    return np.sort(rng.permutation(n)[: config.max_fit_agents]).astype(np.int64)


def pairwise_ari(labelings: Sequence[IntArray]) -> Float64Array:
    """(M, M) adjusted Rand index between M labelings of the same agents (1 on the diagonal)."""
    m = len(labelings)
    out = np.ones((m, m))
    for i in range(m):
        for j in range(i + 1, m):
            out[i, j] = out[j, i] = adjusted_rand_score(labelings[i], labelings[j])
    return out


def _summary(values: Float64Array) -> dict[str, float] | None:
    return (
        None
        if values.size == 0
        else {"mean": float(values.mean()), "min": float(values.min()), "max": float(values.max())}
    )


def _select(
    spaces: list[LatentSpace], boots: list[LatentSpace], x: FloatArray, config: ContextConfig
) -> LatentSpace:
    """The seeded fit agreeing most with the others; its report gains the space's stability."""
    labels = [s.assign(s.encode(x, config.block_size, config.num_threads)) for s in spaces]
    ari = pairwise_ari(labels)
    m = len(spaces)
    mean_to_others = (ari.sum(axis=1) - 1.0) / max(m - 1, 1)
    chosen = int(np.argmax(mean_to_others)) if m > 1 else 0  # ties go to the lower index
    space = spaces[chosen]
    pairs = ari[np.triu_indices(m, 1)]
    boot_ari = np.array(
        [
            adjusted_rand_score(labels[chosen], b.assign(b.encode(x, config.block_size, config.num_threads)))
            for b in boots
        ]
    )
    assert space.report is not None
    space.report = {
        **space.report,
        "stability": {
            "n_fits": m,
            "chosen_fit": chosen,
            "n_agents": int(x.shape[0]),
            "ari_between_fits": _summary(pairs),
            "ari_chosen_vs_others": _summary(np.delete(ari[chosen], chosen)),
            "bootstrap_fits": len(boots),
            "ari_bootstrap_vs_chosen": _summary(boot_ari),
            "deterministic": space.method == "pca_fallback",
        },
    }
    return space


def fit_contexts(
    features: FeatureTable,
    subset: BoolArray | IntArray | None = None,
    config: ContextConfig = ContextConfig(),
    *,
    progress: bool = False,
    checkpoint_dir: str | os.PathLike[str] | None = None,
    executor: Executor | None = None,
) -> ContextModel:
    """Fit the ego and social latent spaces and their k-means contexts.

    Every (axis, type) space is fitted ``config.n_fits`` times with different seeds (and
    ``config.stability_bootstraps`` more times on bootstrap resamples); the seeded fit whose
    labels agree most with the others' is kept, and the agreement is reported per space
    (``report["spaces"][key]["stability"]``). The fits are independent tasks for ``executor``.

    Args:
        features: the feature table; only the ``subset`` rows are used for fitting.
        subset: (N,) boolean mask or integer row indices of the fitting set (e.g. a setting's
            train split, so that latents z_e', z_s' carry no test information); None = all rows.
        config: stage configuration.
        progress: show a progress bar over the fits on stderr.
        checkpoint_dir: when given, every fit is saved there with a done marker holding its
            fingerprint (``space_fingerprint``); a later call with the same config and fitting
            rows loads it instead of refitting, so an interrupted job resumes.
        executor: runs the fits (``longcomp_bench.parallel``); default: one after the other in
            this process. The result does not depend on it.

    Returns:
        The fitted model; ``model.predict(features)`` labels every row, fitted or not.

    Raises:
        ContextModelError: an empty fitting set, a bad subset, or non-finite features.

    Warns:
        ContextFallbackWarning: for each (axis, type) fitted with the PCA fallback.
    """
    from longcomp_bench.parallel import SequentialExecutor

    rows = _subset_rows(features, subset)
    if rows.size == 0:
        raise ContextModelError("the fitting set is empty: no agents to fit the context model on")
    _check_finite(features, rows)
    fit_types = features.object_type[rows]
    schemas = {"ego": features.ego_schema, "social": features.social_schema}
    spaces_x: dict[str, np.ndarray] = {}
    jobs: list[_FitJob] = []
    for object_type in _ordered_types(fit_types):
        for axis in AXES:
            key = f"{axis}/{object_type}"
            values = features.ego if axis == "ego" else features.social
            x_type = values[rows[fit_types == object_type]]
            x = x_type[_fit_sample(config, key, x_type.shape[0])]
            spaces_x[key] = x
            deterministic = x.shape[0] < config.fallback_threshold  # the PCA fallback: one fit is all fits
            fits = [("seed", j) for j in range(1 if deterministic else config.n_fits)]
            fits += [("bootstrap", b) for b in range(config.stability_bootstraps)]
            for fit in fits:
                name = f"{fit[0]}-{fit[1]}"
                folder = fingerprint = None
                if checkpoint_dir is not None:
                    base = Path(checkpoint_dir) / space_folder(axis, object_type)
                    folder = str(base if fit == ("seed", 0) else base.parent / f"{base.name}.{name}")
                    fingerprint = space_fingerprint(
                        config, axis, object_type, schemas[axis], x, "" if fit == ("seed", 0) else name
                    )
                jobs.append(
                    _FitJob(
                        axis, object_type, x, schemas[axis].scaled_mask(), config, fit, folder, fingerprint
                    )
                )
    runner = executor if executor is not None else SequentialExecutor(progress=progress)
    fitted = list(runner.map(_run_fit, jobs, desc="context fits"))
    spaces: dict[str, LatentSpace] = {}
    for key, x in spaces_x.items():
        seeded = [
            sp
            for job, sp in zip(jobs, fitted)
            if f"{job.axis}/{job.object_type}" == key and job.fit[0] == "seed"
        ]
        boots = [
            sp
            for job, sp in zip(jobs, fitted)
            if f"{job.axis}/{job.object_type}" == key and job.fit[0] == "bootstrap"
        ]
        spaces[key] = _select(seeded, boots, x, config)
    return ContextModel(
        config,
        features.ego_schema,
        features.social_schema,
        spaces,
        int(rows.size),
        environment=build_environment(),
    )
