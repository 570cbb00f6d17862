# The planner replicas, serving the learned planner (configmap.yaml). CPU (BENCHMARKS.md,
# the load generator's tables, 2-core VM): one frame already uses both cores (more streams
# or more replicas on the same two cores add little throughput), so a replica is given
# 2 CPUs and scaled out, not up. Memory: BENCHMARKS.md
# ("Memory of one frame"): the learned planner's peak RSS is 85 MiB for a 20 000-point
# frame and 109 MiB for a 921 600-point (1280×720) one; the queue holds at most 64 frames of
# at most 16 MiB, and a batch holds up to 4 frames' activations, so 1 GiB is requested and
# 2 GiB is the limit. Under 10 minutes of 2-4x overload ("Overload: the soak", analytic
# planner, 20 000-point frames) a server's resident set stayed at 108-118 MiB.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: multigrasp
  namespace: multigrasp
  labels:
    app.kubernetes.io/name: multigrasp
spec:
  replicas: 3
  revisionHistoryLimit: 5
  selector:
    matchLabels:
      app.kubernetes.io/name: multigrasp
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxUnavailable: 0
      maxSurge: 1
  template:
    metadata:
      labels:
        app.kubernetes.io/name: multigrasp
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9464"
        prometheus.io/path: /metrics
    spec:
      automountServiceAccountToken: false
      # preStop sleep (5 s) + shutdown_grace_ms (10 s) + 5 s margin for the process to exit.
      terminationGracePeriodSeconds: 20
      securityContext:
        runAsNonRoot: true
        runAsUser: 65532
        runAsGroup: 65532
        # Secret files are root-owned 0440; fsGroup makes them readable by the server's group.
        fsGroup: 65532
        seccompProfile:
          type: RuntimeDefault
      topologySpreadConstraints:
        - maxSkew: 1
          topologyKey: kubernetes.io/hostname
          whenUnsatisfiable: ScheduleAnyway
          labelSelector:
            matchLabels:
              app.kubernetes.io/name: multigrasp
      containers:
        - name: planner
          # Push the image built from deploy/docker/Dockerfile and name it here.
          image: multigrasp:0.1.0
          imagePullPolicy: IfNotPresent
          args: ["serve"]
          env:
            - name: MULTIGRASP_CONFIG
              value: /etc/multigrasp/config/multigrasp.toml
            - name: RUST_LOG
              value: info
          ports:
            - name: grpc
              containerPort: 50051
            - name: metrics
              containerPort: 9464
            - name: health
              containerPort: 8081
          resources:
            requests:
              cpu: "2"
              memory: 1Gi
            limits:
              memory: 2Gi
          # Native gRPC probes (Kubernetes ≥ 1.27) on the plaintext health port. The
          # server turns NOT_SERVING when it starts draining, so readiness takes a
          # terminating pod out of the endpoints at once.
          startupProbe:
            grpc:
              port: 8081
              service: multigrasp.v1.GraspPlanner
            periodSeconds: 2
            failureThreshold: 60
          readinessProbe:
            grpc:
              port: 8081
              service: multigrasp.v1.GraspPlanner
            periodSeconds: 5
            timeoutSeconds: 2
            failureThreshold: 2
          livenessProbe:
            grpc:
              port: 8081
              service: ""
            periodSeconds: 10
            timeoutSeconds: 3
            failureThreshold: 3
          lifecycle:
            # Keep serving while the endpoint removal reaches DNS and the clients' resolvers;
            # SIGTERM then starts the drain. A sleep action: the image has no shell.
            preStop:
              sleep:
                seconds: 5
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: config
              mountPath: /etc/multigrasp/config
              readOnly: true
            - name: tls
              mountPath: /etc/multigrasp/tls
              readOnly: true
            - name: tokens
              mountPath: /etc/multigrasp/auth
              readOnly: true
      volumes:
        - name: config
          configMap:
            name: multigrasp-config
        - name: tls
          secret:
            secretName: multigrasp-tls
            defaultMode: 0440
        - name: tokens
          secret:
            secretName: multigrasp-tokens
            defaultMode: 0440
