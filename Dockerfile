# The console on its built-in indexer emulator, as `make run` starts it.
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1
WORKDIR /opt/stewart-console

COPY pyproject.toml README.md ./
COPY stewart_core ./stewart_core
COPY server ./server
COPY web ./web
RUN pip install --no-cache-dir .

# The token is generated on first start unless STEWART_TOKEN is set; binding 0.0.0.0 needs one.
ENV STEWART_TOKEN=""
EXPOSE 8000 8080
VOLUME ["/root/.local/share/stewart-console"]
CMD ["sh", "-c", "exec stewart serve --host 0.0.0.0 --port 8000 --viser-port 8080 --emulator ${STEWART_TOKEN:+--token $STEWART_TOKEN}"]
