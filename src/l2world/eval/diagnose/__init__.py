"""``l2world diagnose WHAT``: the paper's diagnostics of in-context learning (Sec. 4, appendix
C), each one command over any registered world model through the protocol
(``models.base``), each writing one JSON result (``common.result_path``) from which
``report.diagnostics`` draws its figures and its section of the report.

    shuffle            context observations permuted, actions in place (shuffle.py)
    checkpoints        several checkpoints of one run side by side (checkpoints.py)
    memory-map         t-SNE and silhouette of the recurrent memory per layer (memory.py)
    predictive-coding  o_T replaced by the model's prediction: the loss afterwards (predictive.py)
    horizon            the restart control: the metric lost with w steps of context (horizon.py)
    bme                cart-pole: best-matching error against the model's error (bme.py)
"""

DIAGNOSTICS = ("shuffle", "checkpoints", "memory-map", "predictive-coding", "horizon", "bme")
