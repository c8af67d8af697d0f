"""One router per resource (FastAPI's own layout): each route is a few lines asking the console."""
