"""MTR on agent-centric caches: ``data`` (cache and Dataset), ``model`` (network, loss, NMS), ``train``."""
