/* The companion's pulse: a thread of its own that stamps CLOCK_MONOTONIC (ns) into one word
 * of the shared region every period, at SCHED_FIFO where the system allows it.
 *
 * The loop judges the companion alive by this word moving (controller/loop/parent.py). A
 * SIGKILLed process runs no thread of its own again, so the word stops at once, while the
 * kernel's teardown of the process (what getppid() and a pidfd wait for) takes 0.2-0.7 s on
 * a loaded VM. No Python, no GIL: the companion's busy work cannot delay a beat, and at
 * SCHED_FIFO ordinary CPU hogs cannot either. Every signal is blocked in the thread, so the
 * companion's handlers keep running in its main thread. */
#define _GNU_SOURCE
#include <errno.h>
#include <pthread.h>
#include <sched.h>
#include <signal.h>
#include <stdint.h>
#include <stdlib.h>
#include <time.h>

struct pulse {
    volatile int64_t *word;
    int64_t period_ns;
    volatile int stop;
    pthread_t thread;
};

static int64_t now_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (int64_t)ts.tv_sec * 1000000000LL + ts.tv_nsec;
}

static void *beat(void *arg)
{
    struct pulse *p = arg;
    int64_t next = now_ns();
    while (!p->stop) {
        int64_t now = now_ns();
        __atomic_store_n(p->word, now, __ATOMIC_RELEASE);
        next += p->period_ns;
        if (next <= now) /* behind (a stall): the next beat one period from now, no burst */
            next = now + p->period_ns;
        struct timespec ts = {next / 1000000000LL, next % 1000000000LL};
        while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, NULL) == EINTR) {
        }
    }
    return NULL;
}

static int spawn(struct pulse *p, int priority, int cpu)
{
    pthread_attr_t attr;
    struct sched_param param = {.sched_priority = priority};
    int err = pthread_attr_init(&attr);
    if (err)
        return err;
    if (priority > 0) {
        pthread_attr_setinheritsched(&attr, PTHREAD_EXPLICIT_SCHED);
        pthread_attr_setschedpolicy(&attr, SCHED_FIFO);
        pthread_attr_setschedparam(&attr, &param);
    }
    if (cpu >= 0) {
        cpu_set_t set;
        CPU_ZERO(&set);
        CPU_SET(cpu, &set);
        pthread_attr_setaffinity_np(&attr, sizeof set, &set);
    }
    pthread_attr_setstacksize(&attr, 65536);
    err = pthread_create(&p->thread, &attr, beat, p);
    pthread_attr_destroy(&attr);
    return err;
}

/* Start beating into *word every period_ns, on CPU cpu (-1: any). *fifo_err: 0 when the
 * thread runs at SCHED_FIFO priority, else the errno that refused it (the thread then runs
 * time-shared). Returns the handle for pulse_stop, or NULL when no thread could be made
 * (*fifo_err: why). */
void *pulse_start(int64_t *word, int64_t period_ns, int priority, int cpu, int *fifo_err)
{
    struct pulse *p = calloc(1, sizeof *p);
    if (p == NULL)
        return NULL;
    p->word = word;
    p->period_ns = period_ns;
    sigset_t all, old;
    sigfillset(&all);
    pthread_sigmask(SIG_SETMASK, &all, &old); /* the thread inherits the mask */
    int err = spawn(p, priority, cpu);
    *fifo_err = err;
    if (err == EPERM || err == EINVAL || err == ENOTSUP)
        err = spawn(p, 0, cpu);
    if (err == EINVAL && cpu >= 0) /* that CPU is not ours after all: any */
        err = spawn(p, 0, -1);
    pthread_sigmask(SIG_SETMASK, &old, NULL);
    if (err) {
        free(p);
        *fifo_err = err;
        return NULL;
    }
    return p;
}

/* Stop the thread and wait for it: after this the word is never written again. */
void pulse_stop(void *handle)
{
    struct pulse *p = handle;
    if (p == NULL)
        return;
    p->stop = 1;
    pthread_join(p->thread, NULL);
    free(p);
}
