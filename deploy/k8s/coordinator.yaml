# The coordinator of run r1 and the Service the workers reach it by (deploy/README.md). A
# StatefulSet of one: Kubernetes never runs two pods of it at once, and two coordinators must
# never serve one ledger. The ledger lives on a volume of the coordinator's own (`--ledger`, a
# ReadWriteOnce claim from volumeClaimTemplates): SQLite's locking is not for network file
# systems, and the shared run volume usually is one.
apiVersion: v1
kind: Service
metadata:
  name: hugs-coordinator
  labels:
    app.kubernetes.io/name: hugs
    app.kubernetes.io/component: coordinator
spec:
  selector:
    app.kubernetes.io/name: hugs
    app.kubernetes.io/component: coordinator
  ports:
    - name: zenoh
      protocol: TCP
      port: 7447
      targetPort: 7447
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: hugs-coordinator
  labels:
    app.kubernetes.io/name: hugs
    app.kubernetes.io/component: coordinator
spec:
  serviceName: hugs-coordinator
  replicas: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: hugs
      app.kubernetes.io/component: coordinator
  template:
    metadata:
      labels:
        app.kubernetes.io/name: hugs
        app.kubernetes.io/component: coordinator
    spec:
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        fsGroupChangePolicy: OnRootMismatch
        seccompProfile:
          type: RuntimeDefault
      initContainers:
        # The scene catalog, built once: a restarted coordinator keeps the one its run started with.
        - name: catalog
          image: registry.example.invalid/hugs:0.1.0
          command:
            - sh
            - -c
            - >-
              test -e /data/run/scenes.parquet ||
              exec /opt/hugs/target/release/hugs scenes build --objects builtin --max-poses 6
              --out /data/run/scenes.parquet
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: run
              mountPath: /data/run
            - name: tmp
              mountPath: /tmp
      containers:
        - name: coordinator
          image: registry.example.invalid/hugs:0.1.0
          command: ["/opt/hugs/target/release/hugs"]
          # The run flags: a restart must give the same ones (the ledger refuses others).
          args:
            - coordinator
            - --zenoh-config=/etc/hugs/secrets/coordinator.json5
            - --listen=tls/0.0.0.0:7447
            - --scenes=/data/run/scenes.parquet
            - --out=/data/run
            - --ledger=/var/lib/hugs/ledger.sqlite
            - --run-id=r1
            - --job-size=8
            - --budget=40
            - --seed=0
          ports:
            - name: zenoh
              containerPort: 7447
              protocol: TCP
          resources:
            requests:
              cpu: "2"
              memory: 2Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: run
              mountPath: /data/run
            - name: ledger
              mountPath: /var/lib/hugs
            - name: secrets
              mountPath: /etc/hugs/secrets
              readOnly: true
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: run
          persistentVolumeClaim:
            claimName: hugs-run
        # kubectl create secret generic hugs-secrets --from-file=<the folder of hugs secrets init>
        - name: secrets
          secret:
            secretName: hugs-secrets
            defaultMode: 288 # 0440: the files are root:10001 (fsGroup)
            items:
              - { key: ca.pem, path: ca.pem }
              - { key: coordinator.pem, path: coordinator.pem }
              - { key: coordinator.key, path: coordinator.key }
              - { key: coordinator.json5, path: coordinator.json5 }
        - name: tmp
          emptyDir: {}
  volumeClaimTemplates:
    - metadata:
        name: ledger
      spec:
        accessModes: ["ReadWriteOnce"]
        resources:
          requests:
            storage: 1Gi
