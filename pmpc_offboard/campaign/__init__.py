"""Evaluation campaigns: the ``reproduce`` harness over a grid of conditions, controllers and seeds.

``spec`` reads the campaign file into a plan of cells, ``cells`` runs and stores one cell,
``engines`` runs cells on a local process pool or on Ray, ``runner`` drives a campaign (resume,
Ctrl-C, live view), ``stats`` and ``report`` turn the cells into ``campaign.json``,
``campaign.md`` and figures.
"""
