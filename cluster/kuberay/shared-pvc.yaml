# The sweep output directory (checkpoints, replay buffers, sweep.json, trial run dirs) must be one filesystem
# that the head and every worker see: a ReadWriteMany volume (EFS, Filestore, Azure Files, CephFS, NFS).
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: rma3c-shared
  namespace: rma3c
  labels: {app.kubernetes.io/name: rma3c-ray}
spec:
  accessModes: [ReadWriteMany]
  storageClassName: efs-sc   # your cluster's RWX storage class
  resources:
    requests: {storage: 200Gi}
