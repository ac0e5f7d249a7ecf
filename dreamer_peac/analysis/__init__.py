"""Analysis commands: they read run folders (and, for t-SNE, a snapshot's agent) and nothing else.

- `report`: per-task tables, rliable aggregate metrics and learning curves from fine-tuning runs
  (`dreamer_peac.analysis.report.run_report`, CLI `report_main(argv)`).
- `tsne`: zero-shot rollouts of a pre-trained policy on chosen embodiments, t-SNE of the RSSM
  features and a separation score (`dreamer_peac.analysis.tsne.run_tsne` / `tsne_from_features`).

Submodules are imported lazily (rliable, scikit-learn and matplotlib are slow to import).
"""

__all__ = ["report", "tsne"]
