# KubeRay RayCluster for rma3c-ray sweeps (KubeRay >= 1.5.1, Ray 2.60.0). Long-lived: run sweeps on it with
#   kubectl -n rma3c exec -it $(kubectl -n rma3c get pod -l ray.io/node-type=head,ray.io/cluster=rma3c -o name) -- \
#     bash -lc 'cd /home/ray/rma3c-ray && rma3c-ray sweep sweeps/paper.yaml --address auto \
#               --tracking-uri http://mlflow.rma3c-mlflow:5000 --out /shared/sweeps_out'
# Ray dashboard: bound to the head pod's 127.0.0.1 only; reach it with
#   kubectl -n rma3c port-forward $(kubectl -n rma3c get pod -l ray.io/node-type=head,ray.io/cluster=rma3c -o name) 8265:8265
# (port-forward connects inside the pod, so a loopback-bound dashboard works); the dashboard asks for the token:
#   kubectl -n rma3c get secret rma3c -o jsonpath='{.data.auth_token}' | base64 -d   (the Secret KubeRay generated; see
#   `kubectl -n rma3c get secrets -l ray.io/cluster=rma3c` if your KubeRay version names it differently)
# Prerequisites (cluster/README.md): the image (cluster/Dockerfile), the shared volume (shared-pvc.yaml), the
# MLflow server (mlflow.yaml) and the Optuna database secret:
#   kubectl -n rma3c create secret generic rma3c-optuna-db --from-literal=url='postgresql+psycopg2://optuna:PASSWORD@postgres:5432/optuna'
apiVersion: ray.io/v1
kind: RayCluster
metadata:
  name: rma3c
  namespace: rma3c   # namespaces.yaml: MLflow admits this namespace only (a pod cannot claim another's)
  labels: {app.kubernetes.io/name: rma3c-ray}
spec:
  rayVersion: "2.60.0"
  # Ray token authentication: KubeRay generates a random token in a Secret (key auth_token) and sets
  # RAY_AUTH_MODE=token and RAY_AUTH_TOKEN (from that Secret) in every Ray container. To bring your own token:
  # authOptions: {mode: token, secretName: my-ray-token} (a Secret with key auth_token).
  authOptions:
    mode: token
  enableInTreeAutoscaling: false
  headGroupSpec:
    serviceType: ClusterIP  # never LoadBalancer/NodePort: GCS and dashboard stay inside the cluster
    rayStartParams:
      num-cpus: "0"                 # the sweep driver and Tune controller only; trials run on workers
      dashboard-host: "127.0.0.1"   # kubectl port-forward reaches it; nothing else does
    template:
      spec:
        securityContext: {runAsNonRoot: true, runAsUser: 1000, fsGroup: 100}
        containers:
          - name: ray-head
            image: ghcr.io/your-org/rma3c-ray:0.1.0   # docker build -f cluster/Dockerfile . (see cluster/README.md)
            env: &rma3c-env
              - name: MLFLOW_TRACKING_URI
                value: http://mlflow.rma3c-mlflow:5000
              - name: OPTUNA_STORAGE          # rma3c-ray tune reads it (no --storage: ps would show the password)
                valueFrom:
                  secretKeyRef: {name: rma3c-optuna-db, key: url}
              - name: MLFLOW_TRACKING_USERNAME   # only if the MLflow server runs with --app-name basic-auth
                valueFrom:
                  secretKeyRef: {name: rma3c-mlflow-auth, key: username, optional: true}
              - name: MLFLOW_TRACKING_PASSWORD
                valueFrom:
                  secretKeyRef: {name: rma3c-mlflow-auth, key: password, optional: true}
            ports:
              - {containerPort: 6379, name: gcs-server}
              - {containerPort: 8265, name: dashboard}
            resources:
              requests: {cpu: "2", memory: 8Gi}
              limits: {cpu: "2", memory: 8Gi}
            volumeMounts: &rma3c-mounts
              - {name: shared, mountPath: /shared}        # sweep output dirs: checkpoints, sweep.json
              - {name: dshm, mountPath: /dev/shm}
        volumes: &rma3c-volumes
          - name: shared
            persistentVolumeClaim: {claimName: rma3c-shared}   # ReadWriteMany (shared-pvc.yaml)
          - name: dshm
            emptyDir: {medium: Memory, sizeLimit: 2Gi}
  workerGroupSpecs:
    - groupName: cpu
      replicas: 4
      minReplicas: 1
      maxReplicas: 16
      rayStartParams:
        num-cpus: "8"   # one trial per CPU (sweep files: resources.cpus_per_trial)
      template:
        spec:
          securityContext: {runAsNonRoot: true, runAsUser: 1000, fsGroup: 100}
          containers:
            - name: ray-worker
              image: ghcr.io/your-org/rma3c-ray:0.1.0
              env: *rma3c-env
              resources:
                requests: {cpu: "8", memory: 16Gi}
                limits: {cpu: "8", memory: 16Gi}
              volumeMounts: *rma3c-mounts
          volumes: *rma3c-volumes
