# The run directory: the catalog, the workers' shards, the statistics and (for now) the
# coordinator's ledger. Every pod of the run mounts it at /data/run, so it must be
# ReadWriteMany (NFS, CephFS, a Lustre or GPFS CSI driver, ...) and writable by uid 10001.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: hugs-run
  labels:
    app.kubernetes.io/name: hugs
spec:
  accessModes: ["ReadWriteMany"]
  # storageClassName: nfs   # a class that offers ReadWriteMany
  resources:
    requests:
      storage: 500Gi
