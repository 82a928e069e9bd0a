# foamlab lab image: `foamlab serve` on 0.0.0.0:8000, data on a volume, numba cache warm;
# with MKL PARDISO for G* (the `fast` extra) and the Dask executor (`dask`).
#   docker build -t foamlab .
#   docker run -p 8000:8000 -v foamlab-data:/data -e FOAMLAB_TOKEN=change-me foamlab
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    NUMBA_CACHE_DIR=/opt/numba-cache \
    FOAMLAB_DATA_DIR=/data

WORKDIR /app
COPY pyproject.toml README.md ./
COPY backend ./backend
COPY frontend ./frontend
RUN pip install '.[fast,dask]' \
    && mkdir -p /opt/numba-cache /data \
    # compile every numba kernel once, at build time, into NUMBA_CACHE_DIR
    && python -c "from foamlab.service.jobs.worker import warm_up; print('warm-up', warm_up(), 's')" \
    && useradd --system --uid 10001 --home /data foamlab \
    && chown -R foamlab /data \
    && chmod -R a+rX /opt/numba-cache

USER foamlab
VOLUME ["/data"]
EXPOSE 8000
HEALTHCHECK --interval=30s --timeout=5s --start-period=60s \
    CMD python -c "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/api/health', timeout=4)"
CMD ["foamlab", "serve", "--host", "0.0.0.0", "--port", "8000", "--data", "/data"]
