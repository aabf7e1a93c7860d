"""HTTP layer: the router gathering every domain's endpoints, and shared dependencies."""
