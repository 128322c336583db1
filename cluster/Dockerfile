# Image for the Kubernetes manifests (cluster/kuberay/): Ray 2.60.0 (ray[default]: dashboard, autoscaler), this
# project with torch 2.13.0 (CPU wheel, installed first), PostgreSQL and S3 clients for MLflow and Optuna.
#   docker build -f cluster/Dockerfile -t ghcr.io/your-org/rma3c-ray:0.1.0 .      (from the repository root)
# cluster/Dockerfile.dockerignore keeps .venv, local stores and run outputs out of the build context.
FROM rayproject/ray:2.60.0-py311-cpu

WORKDIR /home/ray/rma3c-ray
COPY --chown=1000:100 . .
RUN pip install --no-cache-dir "torch==2.13.0" --index-url https://download.pytorch.org/whl/cpu \
 && pip install --no-cache-dir -e . "ray[default]==2.60.0" psycopg2-binary boto3 \
 && rma3c-ray toy > /dev/null
