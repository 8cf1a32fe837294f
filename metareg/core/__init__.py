"""The paper's core: the model, its losses and metrics, and the baselines it is compared with.

Read it end to end in this order:

1. ``ops``        point ops: farthest-point sampling, ball query, kNN, grouping, interpolation
2. ``layers``     ``MetaLinear`` (theta_1 + theta_2), ``SharedMLP``, ``SetConv``, ``FlowEmbedding``,
                  ``SetUpConv``, ``FeaturePropagation``
3. ``learner``    ``RegistrationLearner``: FlowNet3D built from those layers (paper Sec. 3.2);
   ``meta``       ``TaskEncoder`` (VAE), ``HyperNetwork`` and the full ``MetaRegistration`` (Sec. 3.3)
4. ``losses``     flow, cycle-consistency, VAE and Chamfer terms (Sec. 3.4);
   ``metrics``    the tables' EPE, accuracies and rigid-transform errors
5. ``baselines``  the other rows of the tables: FlowNet3D EM / LM, ICP, a per-pair neural prior

``config`` holds the dataclasses and presets every file above reads; ``summary`` counts the
parameters and memory of a configuration. Clouds are (B, N, 3) and per-point features (B, N, C)
throughout. Nothing here imports the engine, the data or the clients around it.
"""
