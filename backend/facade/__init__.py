"""Parts of the `backend.api.Engine` facade, one module per concern (import `backend.api`, not these)."""
