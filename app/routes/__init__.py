"""HTTP routers: thin adapters from requests to services; one module per resource plus pages."""
