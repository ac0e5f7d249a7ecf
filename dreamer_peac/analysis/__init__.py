"""Analysis commands: they read run folders (and, for t-SNE and eval, a snapshot's agent) and nothing else.

- `report`: per-task tables, rliable aggregate metrics and learning curves from fine-tuning runs, rows
  in the paper's order and groups, one row per (method, protocol variant)
  (`dreamer_peac.analysis.report.run_report`, CLI `report_main(argv)`). Its parts: runs (loading),
  experts, scores, layout (the paper's order, as data), tables, robosuite_table (the DrQ
  Robosuite table), aggregates (rliable), figures.
- `tsne`: zero-shot rollouts of a pre-trained policy on chosen embodiments, t-SNE of the RSSM
  features and a separation score (`dreamer_peac.analysis.tsne.run_tsne` / `tsne_from_features`).
- `snapshot_eval`: `dreamer-peac eval` and `dreamer-peac tsne` on a snapshot or checkpoint file.

Submodules are imported lazily (rliable, scikit-learn and matplotlib are slow to import).
"""

__all__ = ["report", "tsne", "snapshot_eval"]
