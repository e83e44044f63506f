"""RepSAM Studio's browser UI (viser): per-tab panels that reach the engine only through `backend.api`.

Entry point: `python app.py` (see `repsam_ui.server.Studio`). Modules: `server` (the process), `client_ui` (one
tab), `scene_panel`, `compare_panel`, `cka_panel`, `jobs_panel`, `session_panel`, and the pure helpers `picking`,
`prompts`, `colors`, `state`, `notify`.
"""
