"""longcomp_bench.contexts: ego and social context labels (``docs/contexts.md``).

Per (axis, object type), an MLP autoencoder trained with MSE + gamma KL(P || Q) (DEC) maps the
standardized feature vector to a 16-d latent z; k-means (k = 11) on z gives the context label
``"<TYPE>/<cluster>"``.
"""

from __future__ import annotations

from longcomp_bench.contexts.config import AXES, ContextConfig
from longcomp_bench.contexts.model import (
    ContextAssignments,
    ContextFallbackWarning,
    ContextModel,
    ContextModelError,
    LatentSpace,
    context_label,
    fit_contexts,
)
from longcomp_bench.contexts.pipeline import (
    Cooccurrence,
    cluster_sizes,
    context_report,
    contexts_of,
    cooccurrence,
    label_features,
    label_table,
    sort_labels,
)
from longcomp_bench.contexts.planted import PlantedFeatures, make_planted_features
from longcomp_bench.contexts.scaler import Standardizer
from longcomp_bench.contexts.store import CONTEXTS_FILE, ContextTable, read_contexts, write_contexts

__all__ = [
    "AXES",
    "CONTEXTS_FILE",
    "ContextAssignments",
    "ContextConfig",
    "ContextFallbackWarning",
    "ContextModel",
    "ContextModelError",
    "ContextTable",
    "Cooccurrence",
    "LatentSpace",
    "PlantedFeatures",
    "Standardizer",
    "cluster_sizes",
    "context_label",
    "context_report",
    "contexts_of",
    "cooccurrence",
    "fit_contexts",
    "label_features",
    "label_table",
    "make_planted_features",
    "read_contexts",
    "sort_labels",
    "write_contexts",
]
