# The shared MLflow tracking server the sweeps log to (Service "mlflow", port 5000): runs in PostgreSQL,
# artifacts in S3, proxied by the server (clients need no S3 credentials). Secrets, created beforehand:
#   kubectl -n rma3c-mlflow create secret generic rma3c-mlflow-db --from-literal=uri='postgresql://mlflow:PASSWORD@postgres:5432/mlflow'
#   kubectl -n rma3c-mlflow create secret generic rma3c-mlflow-s3 --from-literal=AWS_ACCESS_KEY_ID=... --from-literal=AWS_SECRET_ACCESS_KEY=...
# (or IRSA / workload identity instead of keys). The image needs mlflow==3.18.*, psycopg2-binary and boto3: the
# project image (cluster/Dockerfile) has them. Reach the UI with
#   kubectl -n rma3c-mlflow port-forward svc/mlflow 5000:5000     and open http://127.0.0.1:5000
# Exposing it beyond the cluster: an Ingress with authentication (OAuth2 proxy / basic auth) and TLS, and the
# public host name in --allowed-hosts (cluster/README.md, dashboards/README.md).
apiVersion: apps/v1
kind: Deployment
metadata:
  name: mlflow
  namespace: rma3c-mlflow
  labels: {app.kubernetes.io/name: mlflow}
spec:
  replicas: 1
  selector:
    matchLabels: {app.kubernetes.io/name: mlflow}
  template:
    metadata:
      labels: {app.kubernetes.io/name: mlflow}
    spec:
      securityContext: {runAsNonRoot: true, runAsUser: 1000}
      containers:
        - name: mlflow
          image: ghcr.io/your-org/rma3c-ray:0.1.0
          command: [mlflow, server]
          # the backend store URI (it holds the database password) comes from the env var MLFLOW_BACKEND_STORE_URI,
          # not from an argument: arguments show in `ps` and in the pod spec
          args:
            - --artifacts-destination=s3://your-bucket/rma3c-mlflow
            - --host=0.0.0.0          # inside the pod: the Service must reach it; the NetworkPolicy below limits who
            - --port=5000
            - --workers=4
            - --allowed-hosts=mlflow.rma3c-mlflow,mlflow.rma3c-mlflow:5000,mlflow.rma3c-mlflow.svc.cluster.local:5000,localhost:5000,127.0.0.1:5000
            # users and passwords (MLflow's basic-auth app): add --app-name=basic-auth, a Secret with the admin
            # password as MLFLOW_AUTH_ADMIN_PASSWORD (first start only), MLFLOW_FLASK_SERVER_SECRET_KEY, and the
            # Secret rma3c-mlflow-auth (username/password) that the Ray pods pass as MLFLOW_TRACKING_USERNAME/PASSWORD
          env:
            - name: MLFLOW_BACKEND_STORE_URI
              valueFrom:
                secretKeyRef: {name: rma3c-mlflow-db, key: uri}
            - name: AWS_ACCESS_KEY_ID
              valueFrom:
                secretKeyRef: {name: rma3c-mlflow-s3, key: AWS_ACCESS_KEY_ID, optional: true}
            - name: AWS_SECRET_ACCESS_KEY
              valueFrom:
                secretKeyRef: {name: rma3c-mlflow-s3, key: AWS_SECRET_ACCESS_KEY, optional: true}
            - name: MLFLOW_SERVER_ENABLE_JOB_EXECUTION   # GenAI job runner: not used by rma3c-ray
              value: "false"
          ports:
            - {containerPort: 5000, name: http}
          readinessProbe:
            httpGet: {path: /health, port: 5000, httpHeaders: [{name: Host, value: "localhost:5000"}]}
            periodSeconds: 10
          resources:
            requests: {cpu: "1", memory: 2Gi}
            limits: {cpu: "2", memory: 4Gi}
---
apiVersion: v1
kind: Service
metadata:
  name: mlflow
  namespace: rma3c-mlflow
  labels: {app.kubernetes.io/name: mlflow}
spec:
  type: ClusterIP
  selector: {app.kubernetes.io/name: mlflow}
  ports:
    - {name: http, port: 5000, targetPort: 5000}
---
# Only the Ray pods (and port-forwards, which enter through the kubelet) reach MLflow: pods of the namespace
# rma3c (its name label is set by the API server, so no pod elsewhere can claim it; a pod label alone can be
# put on any pod by anyone who may create one) that belong to a RayCluster.
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: mlflow-from-ray
  namespace: rma3c-mlflow
spec:
  podSelector:
    matchLabels: {app.kubernetes.io/name: mlflow}
  policyTypes: [Ingress]
  ingress:
    - from:
        - namespaceSelector:    # one element with both selectors: the namespace AND the pod must match
            matchLabels: {kubernetes.io/metadata.name: rma3c}
          podSelector:
            matchExpressions:
              - {key: ray.io/cluster, operator: Exists}
      ports:
        - {port: 5000, protocol: TCP}
