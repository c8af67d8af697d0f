# The console on its built-in indexer emulator, as `make run` starts it, reachable from outside
# the container. Binding 0.0.0.0 needs a token the operator chooses:
#   docker build -t stewart-console .
#   docker run -p 8000:8000 -p 8080:8080 -e STEWART_TOKEN=<a long secret> stewart-console
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1
WORKDIR /opt/stewart-console

COPY pyproject.toml README.md ./
COPY stewart_core ./stewart_core
COPY server ./server
COPY web ./web
# Editable, so the page in web/ is served from beside the package, as in a checkout.
RUN pip install --no-cache-dir -e .

EXPOSE 8000 8080
VOLUME ["/root/.local/state/stewart"]
CMD ["stewart", "serve", "--host", "0.0.0.0", "--port", "8000", "--viser-port", "8080", "--emulator"]
