# The workers of run r1: an indexed Job, one pod per index, each a hugs-worker with its stage
# processes (deploy/README.md). A worker exits 0 when the run is finished, so the Job completes
# with the run. A failed pod is replaced by a new one (restartPolicy: Never), whose new name,
# <job>-<JOB_COMPLETION_INDEX>-<random>, is its worker id: unique across restarts.
apiVersion: batch/v1
kind: Job
metadata:
  name: hugs-workers
  labels:
    app.kubernetes.io/name: hugs
    app.kubernetes.io/component: worker
spec:
  completionMode: Indexed
  completions: 4
  parallelism: 4
  # A crash (see "Known problem" in deploy/README.md) costs a lease, not rows: retry each index.
  backoffLimitPerIndex: 5
  template:
    metadata:
      labels:
        app.kubernetes.io/name: hugs
        app.kubernetes.io/component: worker
    spec:
      restartPolicy: Never
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        fsGroupChangePolicy: OnRootMismatch
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: worker
          image: registry.example.invalid/hugs:0.1.0
          command: ["/opt/hugs/target/release/hugs-worker"]
          args:
            - --zenoh-config=/etc/hugs/secrets/worker.json5
            - --connect=tls/hugs-coordinator:7447
            - --run-id=r1
            - --worker-id=$(POD_NAME)
            - --out=/data/run
          env:
            - name: POD_NAME
              valueFrom:
                fieldRef:
                  fieldPath: metadata.name
          # One optimizer process per core of the CPU limit (plus a prior, a filter and a sink).
          resources:
            requests:
              cpu: "8"
              memory: 16Gi
            limits:
              cpu: "8"
              memory: 16Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: run
              mountPath: /data/run
            - name: secrets
              mountPath: /etc/hugs/secrets
              readOnly: true
            # The stages talk over iceoryx2: shared memory in /dev/shm, its files in /tmp/iceoryx2.
            - name: shm
              mountPath: /dev/shm
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: run
          persistentVolumeClaim:
            claimName: hugs-run
        - name: secrets
          secret:
            secretName: hugs-secrets
            defaultMode: 288 # 0440: the files are root:10001 (fsGroup)
            items:
              - { key: ca.pem, path: ca.pem }
              - { key: worker.pem, path: worker.pem }
              - { key: worker.key, path: worker.key }
              - { key: worker.json5, path: worker.json5 }
        - name: shm
          emptyDir:
            medium: Memory
            sizeLimit: 1Gi
        - name: tmp
          emptyDir: {}
