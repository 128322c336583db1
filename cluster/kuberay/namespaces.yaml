# Namespaces and the Ray pods' NetworkPolicy; apply first: kubectl apply -f cluster/kuberay/namespaces.yaml
# Ray in "rma3c", MLflow in "rma3c-mlflow": MLflow's NetworkPolicy (mlflow.yaml) admits pods by the namespace's
# kubernetes.io/metadata.name label, which the API server sets and no pod can claim for itself.
apiVersion: v1
kind: Namespace
metadata:
  name: rma3c
  labels: {app.kubernetes.io/name: rma3c-ray}
---
apiVersion: v1
kind: Namespace
metadata:
  name: rma3c-mlflow
  labels: {app.kubernetes.io/name: mlflow}
---
# Whoever reaches a Ray port (GCS 6379, raylets, object managers, dashboard 8265, client 10001, workers) can run
# code on every node: the Ray pods (raycluster.yaml's and the RayJob's cluster) admit only Ray pods of this
# namespace. kubectl port-forward / exec enter through the kubelet and still work; egress stays open (MLflow,
# the databases, S3).
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: ray-pods-only-from-ray-pods
  namespace: rma3c
spec:
  podSelector:
    matchExpressions:
      - {key: ray.io/cluster, operator: Exists}
  policyTypes: [Ingress]
  ingress:
    - from:
        - podSelector:
            matchExpressions:
              - {key: ray.io/cluster, operator: Exists}
