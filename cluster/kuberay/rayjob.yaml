# KubeRay RayJob: a cluster for one sweep, torn down when the sweep ends (KubeRay >= 1.5.1, Ray 2.60.0).
#   kubectl apply -f cluster/kuberay/rayjob.yaml && kubectl -n rma3c logs -f -l ray.io/cluster -c ray-job-submitter
# The entrypoint runs the paper sweep against the shared MLflow server (Service "mlflow", mlflow.yaml) and keeps
# its output (checkpoints, sweep.json) on the shared volume, so a resubmitted RayJob continues it (--resume).
# Prerequisites: the same as raycluster.yaml (image, shared-pvc.yaml, mlflow.yaml, Secret rma3c-optuna-db).
apiVersion: ray.io/v1
kind: RayJob
metadata:
  name: rma3c-paper-sweep
  namespace: rma3c
  labels: {app.kubernetes.io/name: rma3c-ray}
spec:
  entrypoint: >-
    cd /home/ray/rma3c-ray &&
    if [ -f /shared/sweeps_out/paper/sweep.json ]; then RESUME=--resume; else RESUME=; fi &&
    rma3c-ray sweep sweeps/paper.yaml --address auto --tracking-uri http://mlflow.rma3c-mlflow:5000
    --out /shared/sweeps_out $RESUME
  # The submitter runs as a sidecar of the head pod and reaches the dashboard on localhost: the dashboard can
  # stay bound to 127.0.0.1 (no submitter pod talking to it over the network).
  submissionMode: SidecarMode
  shutdownAfterJobFinishes: true
  ttlSecondsAfterFinished: 3600
  activeDeadlineSeconds: 1209600   # 14 days: the full paper protocol is long
  backoffLimit: 2                  # a retry resumes the sweep (--resume above)
  rayClusterSpec:
    rayVersion: "2.60.0"
    authOptions:
      mode: token    # KubeRay generates the token Secret and sets RAY_AUTH_MODE / RAY_AUTH_TOKEN everywhere
    enableInTreeAutoscaling: false
    headGroupSpec:
      serviceType: ClusterIP
      rayStartParams:
        num-cpus: "0"
        dashboard-host: "127.0.0.1"
      template:
        spec:
          restartPolicy: Never   # SidecarMode: the submitter shares the head pod's fate
          securityContext: {runAsNonRoot: true, runAsUser: 1000, fsGroup: 100}
          containers:
            - name: ray-head
              image: ghcr.io/your-org/rma3c-ray:0.1.0
              env: &rma3c-env
                - name: MLFLOW_TRACKING_URI
                  value: http://mlflow.rma3c-mlflow:5000
                - name: OPTUNA_STORAGE          # `rma3c-ray tune` entrypoints read it (no --storage: ps shows it)
                  valueFrom:
                    secretKeyRef: {name: rma3c-optuna-db, key: url}
                - name: POSTGRES_PASSWORD       # if a tool needs the password alone (never as a plain value)
                  valueFrom:
                    secretKeyRef: {name: rma3c-optuna-db, key: password, optional: true}
                - name: MLFLOW_TRACKING_USERNAME
                  valueFrom:
                    secretKeyRef: {name: rma3c-mlflow-auth, key: username, optional: true}
                - name: MLFLOW_TRACKING_PASSWORD
                  valueFrom:
                    secretKeyRef: {name: rma3c-mlflow-auth, key: password, optional: true}
              resources:
                requests: {cpu: "2", memory: 8Gi}
                limits: {cpu: "2", memory: 8Gi}
              volumeMounts: &rma3c-mounts
                - {name: shared, mountPath: /shared}
                - {name: dshm, mountPath: /dev/shm}
          volumes: &rma3c-volumes
            - name: shared
              persistentVolumeClaim: {claimName: rma3c-shared}
            - name: dshm
              emptyDir: {medium: Memory, sizeLimit: 2Gi}
    workerGroupSpecs:
      - groupName: cpu
        replicas: 8
        minReplicas: 8
        maxReplicas: 8
        rayStartParams:
          num-cpus: "8"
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
