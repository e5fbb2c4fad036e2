# roompose service image. Build: docker build -t roompose .
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 \
    # Inside a container the service must listen beyond loopback, so it needs auth tokens
    # (ROOMPOSE_AUTH__TOKENS): without them `roompose serve` refuses to start (exit 2).
    ROOMPOSE_HTTP__HOST=0.0.0.0 \
    ROOMPOSE_HTTP__PORT=8350 \
    ROOMPOSE_DATABASE__URL=sqlite+aiosqlite:////var/lib/roompose/roompose.db

WORKDIR /app
COPY pyproject.toml requirements.lock README.md ./
COPY service ./service
RUN pip install --no-cache-dir -r requirements.lock && pip install --no-cache-dir --no-deps . && useradd --system --home /var/lib/roompose roompose \
    && mkdir -p /var/lib/roompose && chown roompose /var/lib/roompose

USER roompose
WORKDIR /var/lib/roompose
EXPOSE 8350
# The probe follows ROOMPOSE_HTTP__PORT, so a container run with another port stays healthy.
HEALTHCHECK --interval=10s --timeout=3s --start-period=20s \
    CMD python -c "import os,urllib.request; urllib.request.urlopen('http://127.0.0.1:%s/livez' % os.environ.get('ROOMPOSE_HTTP__PORT', '8350'), timeout=2)" || exit 1
ENTRYPOINT ["roompose"]
CMD ["serve"]
