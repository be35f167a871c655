"""Pictures of runs and evaluations: matplotlib figures (``plots``), match drawings (``draw_matches``), the local BA
window (``local_ba_plot``) and rerun recordings (``rerun_log``). May read ``dm_vo.eval`` metrics; never imported by it."""
