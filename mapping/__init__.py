"""Mapping by touch: proprioceptive odometry, contact surfaces, reconstruction, scoring and reports.

Modules (see ``docs/mapping.md`` for the pipeline and every metric's definition):

``mapping.odometry``
    Unit shapes + grip states -> world poses of every unit (:func:`~mapping.odometry.run_odometry`).
``mapping.contacts``
    World nodes of gripping units -> oriented wall points (:func:`~mapping.contacts.contacts_from_nodes`,
    :func:`~mapping.contacts.oracle_contacts`).
``mapping.reconstruct``
    Swept tube model (:func:`~mapping.reconstruct.fit_tube`) and Poisson surface
    (:func:`~mapping.reconstruct.poisson_surface`); PLY/GLB export.
``mapping.metrics``
    Surface, profile and trajectory metrics (:func:`~mapping.metrics.score_reconstruction`,
    :func:`~mapping.metrics.score_trajectory`, :func:`~mapping.metrics.score_profile`).
``mapping.evaluate``
    One run against its world -> report entry (:func:`~mapping.evaluate.evaluate_run`).
``mapping.report``
    Self-contained offline HTML report (:func:`~mapping.report.write_report`).

Submodules are imported on demand (``from mapping import metrics``); ``mapping`` never imports
``training``.
"""
