# Image for every Canopy service in compose.yaml (the command differs per service).
FROM python:3.11-slim
WORKDIR /app
RUN apt-get update && apt-get install -y --no-install-recommends make && rm -rf /var/lib/apt/lists/*
COPY pyproject.toml requirements.lock README.md ./
COPY twin twin
COPY fleet fleet
COPY backend backend
COPY viewer viewer
COPY migrations migrations
COPY datasets datasets
# CPU build of PyTorch (the default index would pull several GB of CUDA packages)
RUN pip install --no-cache-dir torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu \
 && pip install --no-cache-dir -c requirements.lock -e .
ENV CANOPY_HOME=/data
EXPOSE 8000
CMD ["canopy", "serve", "--host", "0.0.0.0"]
