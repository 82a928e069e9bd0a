FROM python:3.11-slim
WORKDIR /app
COPY . /app
RUN pip install --no-cache-dir . && python -c "import foamlab; foamlab.run(foamlab.presets.get_preset('quick'))"
CMD ["foamlab", "run", "--preset", "quick", "--out", "/data/quick"]
