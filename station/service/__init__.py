"""The station service (`station serve`): several bays in one process, fed by the dashboard, the API and a
batch queue, reporting status and heartbeat to the line's dashboard."""
